"""``Sofa.Core`` stand-in: ``Node``, ``Object`` and ``Data`` with SofaPython3's API shapes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


class Data:
    """A data field: a value, or a link to a parent data field (``"@path.name"``)."""

    def __init__(self, owner: "Base", name: str, value: Any, is_set: bool = False) -> None:
        self._owner = owner
        self._name = name
        self._value = value
        self._set = is_set
        self._parent: Data | None = None
        self._link: str | None = None

    @property
    def value(self) -> Any:
        if self._parent is not None:
            return self._parent.value
        return self._value

    @value.setter
    def value(self, v: Any) -> None:
        self._value = v
        self._set = True

    def getName(self) -> str:
        return self._name

    def getOwner(self) -> "Base":
        return self._owner

    def getParent(self) -> "Data | None":
        return self._parent

    def hasParent(self) -> bool:
        return self._link is not None

    def isSet(self) -> bool:
        return self._set

    def getPathName(self) -> str:
        return f"{self._owner.getPathName()}.{self._name}"

    def getLinkPath(self) -> str:
        return "@" + self.getPathName()

    def getValueString(self) -> str:
        return str(self.value)


def _parse(default: Any, given: Any) -> Any:
    """A keyword argument as SOFA would read it into a data field of the default's type."""
    if isinstance(default, bool):
        if isinstance(given, str):
            return given.strip().lower() in ("1", "true")
        return bool(given)
    if isinstance(default, str):
        return str(given)
    if isinstance(default, float) and np.ndim(given) == 0:
        return float(given)
    if isinstance(given, str):
        given = [float(x) for x in given.split()]
    return np.asarray(given, dtype=float if np.asarray(default).dtype.kind == "f" else None)


class Base:
    """What nodes and objects share: a name and data fields."""

    _defaults: dict[str, Any] = {}

    def __init__(self, name: str, kwargs: dict[str, Any]) -> None:
        self._data: dict[str, Data] = {"name": Data(self, "name", name, True)}
        for key, default in self._defaults.items():
            self._data[key] = Data(self, key, default)
        for key, given in kwargs.items():
            if isinstance(given, str) and given.startswith("@"):
                data = self._data.setdefault(key, Data(self, key, self._defaults.get(key)))
                data._link, data._set = given, True
                continue
            default = self._defaults.get(key, given)
            self._data[key] = Data(self, key, _parse(default, given) if key in self._defaults else given, True)

    def getName(self) -> str:
        return self._data["name"].value

    def findData(self, name: str) -> Data | None:
        return self._data.get(name)

    def getData(self, name: str) -> Data | None:
        return self._data.get(name)

    def getDataFields(self) -> list[Data]:
        return list(self._data.values())

    def __getattr__(self, name: str) -> Any:
        data = self.__dict__.get("_data", {}).get(name)
        if data is None:
            raise AttributeError(name)
        return data


class Object(Base):
    """A component of a node."""

    class_name = "Object"

    def __init__(self, node: "Node", class_name: str, kwargs: dict[str, Any]) -> None:
        self._node = node
        self.class_name = class_name
        super().__init__(kwargs.pop("name", class_name), kwargs)

    def getClassName(self) -> str:
        return self.class_name

    def getTemplateName(self) -> str:
        data = self._data.get("template")
        return "" if data is None else str(data.value)

    def getContext(self) -> "Node":
        return self._node

    def getPathName(self) -> str:
        base = self._node.getPathName()
        return f"{base.rstrip('/')}/{self.getName()}"

    def getLinkPath(self) -> str:
        return "@" + self.getPathName()

    def _resolve_links(self) -> None:
        """Data links (``@path.data``) become parents; object links (``@path``, SOFA's
        ``BaseLink``s such as ``linearSolver``, ``src``) are checked to exist."""
        for data in self._data.values():
            if data._link is None or data._parent is not None:
                continue
            target = data._link[1:]
            if "." in target.rsplit("/", 1)[-1]:
                data._parent = self._node._find_data(target, data.getName())
            else:
                self._node._find_object(target)

    def init(self) -> None:
        """Component behaviour on Sofa.Simulation.init (none by default)."""


class MeshLoader(Object):
    _defaults = {"filename": "", "position": np.zeros((0, 3)), "tetrahedra": np.zeros((0, 4), dtype=np.int64),
                 "scale3d": np.ones(3), "translation": np.zeros(3), "rotation": np.zeros(3)}

    def init(self) -> None:
        import meshio

        if np.any(self._data["rotation"].value != 0):
            raise NotImplementedError("the stand-in loader does not rotate")
        mesh = meshio.read(str(Path(self._data["filename"].value)))
        points = mesh.points * self._data["scale3d"].value + self._data["translation"].value
        tets = np.concatenate([b.data for b in mesh.cells if b.type == "tetra"]).astype(np.int64)
        self._data["position"]._value = np.asarray(points, dtype=float)
        self._data["tetrahedra"]._value = tets


class TopologyContainer(Object):
    _defaults = {"position": np.zeros((0, 3)), "tetrahedra": np.zeros((0, 4), dtype=np.int64), "src": ""}

    def init(self) -> None:
        src = self._data["src"]
        if src._link is not None:
            loader = self._node._find_object(src._link[1:])
            for key in ("position", "tetrahedra"):
                if not self._data[key].isSet():
                    self._data[key]._parent = loader.findData(key)


class MechanicalObject(Object):
    _defaults = {"position": np.zeros((0, 3)), "rest_position": np.zeros((0, 3)), "template": "Vec3d"}

    def init(self) -> None:
        pos = np.asarray(self._data["position"].value, dtype=float).reshape(-1, 3)
        if pos.shape[0] == 0:
            for obj in self._node.objects:
                if "Topology" in obj.getClassName() and obj.findData("position") is not None:
                    candidate = np.asarray(obj.findData("position").value, dtype=float).reshape(-1, 3)
                    if candidate.shape[0]:
                        pos = candidate
                        break
        self._data["position"]._value, self._data["position"]._parent = pos.copy(), None
        self._data["rest_position"]._value = pos.copy()


class UniformMass(Object):
    _defaults = {"totalMass": 0.0, "vertexMass": 0.0}

    def init(self) -> None:
        n = self._node.getMechanicalState().findData("position").value.shape[0]
        if self._data["totalMass"].value > 0:
            self._data["vertexMass"]._value = self._data["totalMass"].value / n
        else:
            self._data["totalMass"]._value = self._data["vertexMass"].value * n


class BoxROI(Object):
    _defaults = {"box": np.zeros((0, 6)), "orientedBox": np.zeros((0, 10)), "position": np.zeros((0, 3)),
                 "indices": np.zeros(0, dtype=np.int64), "drawBoxes": False}

    def init(self) -> None:
        pos = self._data["position"]
        points = np.asarray(pos.value, dtype=float).reshape(-1, 3)
        if points.shape[0] == 0:
            points = self._node.getMechanicalState().findData("rest_position").value
        boxes = np.asarray(self._data["box"].value, dtype=float).reshape(-1, 6)
        inside = np.zeros(points.shape[0], dtype=bool)
        for b in boxes:
            lo, hi = np.minimum(b[:3], b[3:]), np.maximum(b[:3], b[3:])
            inside |= np.all((points >= lo) & (points <= hi), axis=1)
        self._data["indices"]._value = np.flatnonzero(inside)


_GENERIC_DEFAULTS: dict[str, dict[str, Any]] = {
    "TetrahedronFEMForceField": {"youngModulus": np.array([5000.0]), "poissonRatio": np.array([0.45]), "method": "large"},
    "MeshMatrixMass": {"massDensity": np.array([1.0]), "totalMass": 0.0},
    "EulerImplicitSolver": {"rayleighMass": 0.0, "rayleighStiffness": 0.0, "firstOrder": False},
    "FixedConstraint": {"indices": np.zeros(1, dtype=np.int64), "fixAll": False},
    "FixedProjectiveConstraint": {"indices": np.zeros(1, dtype=np.int64), "fixAll": False},
    "PartialFixedConstraint": {"indices": np.zeros(1, dtype=np.int64), "fixAll": False,
                               "fixedDirections": np.ones(3)},
    "RestShapeSpringsForceField": {"points": np.zeros(0, dtype=np.int64), "stiffness": np.array([1.0])},
    "CableConstraint": {"indices": np.zeros(0, dtype=np.int64), "pullPoint": np.zeros(3), "hasPullPoint": True,
                        "value": 0.0, "valueType": "displacement", "minForce": 0.0, "maxForce": 0.0},
    "CableActuator": {"indices": np.zeros(0, dtype=np.int64), "pullPoint": np.zeros(3), "hasPullPoint": True,
                      "minForce": 0.0, "maxForce": 0.0},
    "PositionEffector": {"indices": np.zeros(0, dtype=np.int64), "effectorGoal": np.zeros((0, 3))},
    "BarycentricMapping": {"input": "", "output": "", "mapForces": True, "mapMasses": True},
}

_COMPONENTS: dict[str, type[Object]] = {
    "MeshVTKLoader": MeshLoader, "MeshGmshLoader": MeshLoader,
    "TetrahedronSetTopologyContainer": TopologyContainer, "MeshTopology": TopologyContainer,
    "MechanicalObject": MechanicalObject, "UniformMass": UniformMass, "BoxROI": BoxROI,
}


class Controller(Object):
    """``Sofa.Core.Controller``: a Python component; SOFA calls its ``on<Event>`` methods
    (``onAnimateBeginEvent(event)``, ``event`` a dict with ``type``, ``isHandled``, ``dt``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._node = None  # set by Node.addObject
        self.class_name = type(self).__name__
        Base.__init__(self, kwargs.pop("name", type(self).__name__), kwargs)

    def getContext(self) -> "Node":
        return self._node


def _make(node: "Node", class_name: str, kwargs: dict[str, Any]) -> Object:
    cls = _COMPONENTS.get(class_name)
    if cls is None:
        cls = type(class_name, (Object,), {"_defaults": _GENERIC_DEFAULTS.get(class_name, {})})
    return cls(node, class_name, dict(kwargs))


class Node(Base):
    """A scene-graph node (``Sofa.Core.Node``)."""

    _defaults = {"gravity": np.array([0.0, -9.81, 0.0]), "dt": 0.01}

    def __init__(self, name: str = "unnamed", **kwargs: Any) -> None:
        super().__init__(name, kwargs)
        self._children: list[Node] = []
        self._parents: list[Node] = []
        self._objects: list[Object] = []

    @property
    def children(self) -> list["Node"]:
        return list(self._children)

    @property
    def parents(self) -> list["Node"]:
        return list(self._parents)

    @property
    def objects(self) -> list[Object]:
        return list(self._objects)

    def addChild(self, child: "str | Node", **kwargs: Any) -> "Node":
        node = Node(child, **kwargs) if isinstance(child, str) else child
        node._parents.append(self)
        self._children.append(node)
        return node

    def addObject(self, class_name: "str | Controller", **kwargs: Any) -> Object:
        if isinstance(class_name, Controller):  # a Python controller instance
            class_name._node = self
            self._objects.append(class_name)
            return class_name
        obj = _make(self, class_name, kwargs)
        self._objects.append(obj)
        return obj

    def getChild(self, name: str) -> "Node | None":
        return next((c for c in self._children if c.getName() == name), None)

    def getObject(self, name: str) -> Object | None:
        return next((o for o in self._objects if o.getName() == name), None)

    def getMechanicalState(self) -> Object | None:
        return next((o for o in self._objects if o.getClassName() == "MechanicalObject"), None)

    def getMass(self) -> Object | None:
        return next((o for o in self._objects if o.getClassName().endswith("Mass")), None)

    def getRoot(self) -> "Node":
        node = self
        while node._parents:
            node = node._parents[0]
        return node

    def getPathName(self) -> str:
        if not self._parents:
            return "/"
        return f"{self._parents[0].getPathName().rstrip('/')}/{self.getName()}"

    def getLinkPath(self) -> str:
        return "@" + self.getPathName()

    def __getattr__(self, name: str) -> Any:
        for obj in self.__dict__.get("_objects", []):
            if obj.getName() == name:
                return obj
        for child in self.__dict__.get("_children", []):
            if child.getName() == name:
                return child
        return super().__getattr__(name)

    # -- link resolution and init -------------------------------------------------------

    def _find_object(self, path: str) -> Object:
        """An object by SOFA link path (``loader``, ``../loader``, ``/a/b/loader``): a bare
        name is looked up in this node, then its ancestors."""
        if path.startswith("/"):
            node, parts = self.getRoot(), path.strip("/").split("/")
        else:
            node, parts = self, path.split("/")
        for part in parts[:-1]:
            node = node._parents[0] if part == ".." else node.getChild(part)
            if node is None:
                raise ValueError(f"no node on the link path {path!r}")
        search = node
        while search is not None:
            obj = search.getObject(parts[-1])
            if obj is not None:
                return obj
            if len(parts) > 1:
                break
            search = search._parents[0] if search._parents else None
        raise ValueError(f"no object {path!r} from {self.getPathName()}")

    def _find_data(self, path: str, default_name: str) -> Data:
        obj_path, _, data_name = path.rpartition(".")
        if not obj_path:
            obj_path, data_name = path, default_name
        data = self._find_object(obj_path).findData(data_name)
        if data is None:
            raise ValueError(f"no data {path!r}")
        return data

    def _dispatch(self, method: str, event: dict) -> None:
        for obj in self._objects:
            handler = getattr(type(obj), method, None)
            if handler is not None:
                handler(obj, event)
        for child in self._children:
            child._dispatch(method, event)

    def _init_tree(self) -> None:
        for obj in self._objects:
            obj._resolve_links()
            obj.init()
        for child in self._children:
            child._init_tree()
