"""A stand-in for SofaPython3's ``Sofa`` package, for testing softtrack's scene dump.

SOFA is not on PyPI, so the tests serve a small scene through this package. It mirrors
the shapes of the real bindings (``bindings/Sofa/src/SofaPython3/Sofa/Core/Binding_Node.cpp``,
``Binding_Base.cpp``, ``Binding_BaseObject.cpp``, ``Binding_BaseData.cpp``): nodes with
``children``, ``objects``, ``parents``, ``addChild``, ``addObject(type, **kwargs)``,
``getChild``, ``getObject``, ``getMechanicalState``, ``getPathName``, ``getLinkPath``;
objects with ``getName``, ``getClassName``, ``findData``, ``getData``, ``getPathName``,
``getLinkPath``, ``getContext``; data with ``value``, ``getName``, ``getOwner``,
``getParent``, ``hasParent``, ``isSet``, ``getLinkPath``; ``Sofa.Simulation.init(root)``.

Only the components of a SoftRobots cable robot do anything on ``init`` (loaders read
their file with meshio, topology containers take the loader's arrays, a mechanical object
takes its topology's points, ``BoxROI`` selects the points inside or on its boxes,
``UniformMass`` spreads its total mass); the others keep the data they were given.
"""

from . import Core, Simulation  # noqa: F401
