"""A SoftRobots-style scene of an eight-cable trunk, in mm, kg and s, for the dump tests.

Written as SoftRobots scenes are (the trunk of SoftRobots' examples: ``MeshVTKLoader``,
``TetrahedronSetTopologyContainer``, ``UniformMass totalMass=0.042``,
``TetrahedronFEMForceField youngModulus=450``, the base fixed by a ``BoxROI`` feeding a
``PartialFixedConstraint``, cables in child nodes with ``hasPullPoint=0`` and a
``BarycentricMapping``, an ``Effectors`` node at the tip). Four long cables run inside the
body; four short ones run 1 mm outside it, as cable channels do. ``MESH`` is set by the
test before ``createScene`` is called.
"""

import math

MESH = "trunk.vtk"
LENGTH = 180.0  # mm
BASE_RADIUS, TIP_RADIUS = 12.5, 5.0  # mm


def radius(z):
    return BASE_RADIUS + (TIP_RADIUS - BASE_RADIUS) * z / LENGTH


def cable_points(angle, z_end, offset, inside_fraction, n=10):
    pts = []
    for k in range(n + 1):
        z = z_end * k / n
        r = inside_fraction * radius(z) + offset
        pts.append([r * math.cos(angle), r * math.sin(angle), z])
    return pts


def createScene(rootNode):
    rootNode.findData("gravity").value = [0.0, 0.0, -9810.0]
    rootNode.findData("dt").value = 0.01
    rootNode.addObject("RequiredPlugin", name="SoftRobots")
    rootNode.addObject("FreeMotionAnimationLoop")
    rootNode.addObject("GenericConstraintSolver", tolerance=1e-6, maxIterations=1000)

    simulation = rootNode.addChild("Simulation")
    simulation.addObject("EulerImplicitSolver", name="odesolver", firstOrder="0", rayleighMass="0.1",
                         rayleighStiffness="0.01")
    simulation.addObject("SparseLDLSolver", name="linearSolver")
    simulation.addObject("GenericConstraintCorrection", linearSolver="@linearSolver")

    trunk = simulation.addChild("Trunk")
    trunk.addObject("MeshVTKLoader", name="loader", filename=MESH)
    trunk.addObject("TetrahedronSetTopologyContainer", position="@loader.position",
                    tetrahedra="@loader.tetrahedra", name="container")
    trunk.addObject("TetrahedronSetTopologyModifier")
    trunk.addObject("MechanicalObject", name="dofs", template="Vec3d")
    trunk.addObject("UniformMass", totalMass=0.042)
    trunk.addObject("TetrahedronFEMForceField", template="Vec3d", name="FEM", method="large",
                    poissonRatio=0.45, youngModulus=450)
    trunk.addObject("BoxROI", name="boxROI", box=[[-20, -20, -1], [20, 20, 1]], drawBoxes=False)
    trunk.addObject("PartialFixedConstraint", fixedDirections=[1, 1, 1], indices="@boxROI.indices")

    for i in range(4):
        angle = math.pi / 2 * i
        long_cable = trunk.addChild(f"cableL{i}")
        long_cable.addObject("MechanicalObject", name="meca", position=cable_points(angle, 170.0, 0.0, 0.75))
        long_cable.addObject("CableConstraint", template="Vec3d", name="cable", hasPullPoint="0",
                             indices=list(range(11)), maxPositiveDisp="70", minForce=0)
        long_cable.addObject("BarycentricMapping", name="mapping", mapForces=False, mapMasses=False)
    for i in range(4):
        angle = math.pi / 2 * i + math.pi / 4
        short_cable = trunk.addChild(f"cableS{i}")
        short_cable.addObject("MechanicalObject", name="meca", position=cable_points(angle, 90.0, 1.0, 1.0, n=6))
        short_cable.addObject("CableConstraint", template="Vec3d", name="cable", hasPullPoint="0",
                              indices=list(range(7)), maxPositiveDisp="40", minForce=0)
        short_cable.addObject("BarycentricMapping", name="mapping", mapForces="false", mapMasses="false")

    effectors = trunk.addChild("Effectors")
    effectors.addObject("MechanicalObject", position=[0.0, 0.0, LENGTH])
    effectors.addObject("BarycentricMapping", mapForces=False, mapMasses=False)
    return rootNode
