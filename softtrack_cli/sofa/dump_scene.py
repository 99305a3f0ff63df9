"""Write a SOFA scene's robot as a softtrack config and mesh file (run inside SofaPython3).

From a shell, with SOFA's Python (the one that imports ``Sofa``)::

    python -m softtrack_cli.sofa.dump_scene my_scene.py --out robot/

loads ``my_scene.py``, calls its ``createScene(root)``, runs ``Sofa.Simulation.init(root)``
and writes ``robot/<name>.yaml`` and ``robot/<name>.vtk``. From Python, after ``init``::

    from softtrack_cli.sofa.dump_scene import dump_scene
    dump_scene(root, "robot/")

What is read (SofaPython3 object API only: ``node.children``, ``node.objects``,
``node.getMechanicalState()``, ``obj.getClassName()``, ``obj.findData(name).value``,
``data.getParent()``):

- the body: the node with a tetrahedral FEM force field (``TetrahedronFEMForceField`` and
  kin); its mechanical object's rest positions and its topology's ``tetrahedra``, written
  as a legacy VTK file in the scene's units, every point in SOFA's order (so that SOFA's
  point indices are the file's);
- fixed nodes: ``FixedConstraint`` / ``FixedProjectiveConstraint`` (and
  ``PartialFixedConstraint`` fixing all three directions, ``RestShapeSpringsForceField``
  taken as a clamp) ``indices``; when they come from a ``BoxROI`` that selects exactly them,
  its boxes (SOFA's test: inside or on the box), else the indices;
- cables: every ``CableConstraint`` / ``CableActuator``: its node's positions at
  ``indices``, after ``pullPoint`` when ``hasPullPoint`` is true (the point list then
  starts at the motor), and ``has_pull_point`` as the scene says;
- markers: every ``PositionEffector``'s points, else the points of a mapped mechanical
  object in a node named like an effector, tip or marker;
- material: the force field's ``youngModulus``, ``poissonRatio``; mass: ``UniformMass``
  ``totalMass`` (or ``vertexMass`` × points) as ``total_mass``, ``MeshMatrixMass`` /
  ``DiagonalMass`` ``massDensity`` as ``density``; damping: the nearest
  ``EulerImplicitSolver``'s ``rayleighMass`` and ``rayleighStiffness``.

The config is written in the scene's units with ``units`` stated; the length unit comes
from the gravity's magnitude (9.81, 981 or 9810 for m, cm, mm) unless given. The tracked
outputs are the first marker's x, y, z (its first ``m`` coordinates for ``m < 3`` cables, with
a note); softtrack's ``assemble`` completes the tracking with internal cable combinations when
there are more cables. Only numpy and the standard
library are needed, so this module runs in SOFA's own Python.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

#: Force fields that make a node the deformable body (tetrahedral FEM).
FEM_CLASSES = (
    "TetrahedronFEMForceField",
    "TetrahedralCorotationalFEMForceField",
    "FastTetrahedralCorotationalForceField",
    "TetrahedronHyperelasticityFEMForceField",
)
#: Components that fix the points at their ``indices`` (all three directions).
FIXED_CLASSES = ("FixedConstraint", "FixedProjectiveConstraint", "PartialFixedConstraint",
                 "PartialFixedProjectiveConstraint", "RestShapeSpringsForceField")
#: SoftRobots cable actuators.
CABLE_CLASSES = ("CableConstraint", "CableActuator")
#: SoftRobots effectors whose points become markers.
EFFECTOR_CLASSES = ("PositionEffector",)
#: Node names taken as markers when no effector component is present.
MARKER_NODE_NAME = re.compile(r"effector|tip|marker", re.IGNORECASE)
#: Gravity magnitudes of the length units (SoftRobots scenes: -9810 mm/s²).
GRAVITY_BY_UNIT = {"m": 9.81, "cm": 981.0, "mm": 9810.0}
#: Relative deviation of |g| from those accepted when guessing the unit.
GRAVITY_RTOL = 0.05


class DumpError(Exception):
    """The scene does not describe a robot softtrack can take (the message says why)."""


@dataclass
class DumpResult:
    """What :func:`dump_scene` wrote.

    Attributes
    ----------
    config_path, mesh_path : Path
    config : dict
        The config as written (scene units).
    notes : list of str
        What the config's header comments say about the scene.
    """

    config_path: Path
    mesh_path: Path
    config: dict
    notes: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------------------
# reading the scene graph
# --------------------------------------------------------------------------------------


def _value(obj: Any, name: str, default: Any = None) -> Any:
    data = obj.findData(name)
    if data is None:
        return default
    return data.value


def _array(obj: Any, name: str, cols: int | None = None) -> np.ndarray:
    value = _value(obj, name)
    arr = np.asarray([] if value is None else value, dtype=float)
    if cols is not None:
        arr = arr.reshape(-1, cols)
    return arr


def _indices(obj: Any, name: str = "indices") -> np.ndarray:
    value = _value(obj, name)
    return np.asarray([] if value is None else value, dtype=np.int64).ravel()


def _name(obj: Any) -> str:
    return str(obj.getName())


def _walk(root: Any) -> list[tuple[Any, list[Any]]]:
    """Every node once (depth first, SOFA's order), with its chain of ancestors."""
    out, seen = [], set()

    def visit(node: Any, ancestors: list[Any]) -> None:
        key = node.getPathName()
        if key in seen:
            return
        seen.add(key)
        out.append((node, ancestors))
        for child in node.children:
            visit(child, ancestors + [node])

    visit(root, [])
    return out


def _objects(node: Any, classes: Sequence[str]) -> list[Any]:
    return [o for o in node.objects if o.getClassName() in classes]


def _has_mapping(node: Any) -> bool:
    return any("Mapping" in o.getClassName() for o in node.objects)


def _identifier(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return name if re.match(r"[A-Za-z_]", name) else f"_{name}"


def _unique(names: Iterable[str]) -> list[str]:
    out, count = [], {}
    for n in names:
        if n in count:
            count[n] += 1
            out.append(f"{n}_{count[n]}")
        else:
            count[n] = 0
            out.append(n)
    return out


def _uniform(values: Any, what: str) -> float:
    arr = np.atleast_1d(np.asarray(values, dtype=float)).ravel()
    if arr.size == 0:
        raise DumpError(f"{what} is empty")
    if not np.all(arr == arr[0]):
        raise DumpError(f"{what} varies over the body ({arr.min():g} … {arr.max():g}); softtrack takes one value")
    return float(arr[0])


def length_unit_from_gravity(gravity: Sequence[float]) -> str:
    """The length unit whose standard gravity matches the scene's |g| (m, cm, mm).

    Raises
    ------
    DumpError
        |g| matches none of them (a scene without gravity, or in other units).
    """
    g = float(np.linalg.norm(np.asarray(gravity, dtype=float)))
    for unit, ref in GRAVITY_BY_UNIT.items():
        if abs(g - ref) <= GRAVITY_RTOL * ref:
            return unit
    raise DumpError(
        f"cannot tell the scene's length unit from its gravity |g| = {g:g}; give it (length_unit='mm', "
        "or --length-unit mm)"
    )


def _body_node(nodes: list[tuple[Any, list[Any]]], body: str | None) -> tuple[Any, list[Any], Any]:
    found = [(n, anc, o) for n, anc in nodes for o in _objects(n, FEM_CLASSES)]
    if body is not None:
        found = [f for f in found if f[0].getPathName() == body or _name(f[0]) == body]
    if not found:
        raise DumpError(
            "no tetrahedral FEM body in the scene (a node with one of " + ", ".join(FEM_CLASSES) + ")"
            + (f" named {body!r}" if body else "")
        )
    if len(found) > 1:
        paths = [f[0].getPathName() for f in found]
        raise DumpError(f"several FEM bodies in the scene ({paths}); choose one with body=PATH (--body)")
    return found[0]


def _mesh(node: Any) -> tuple[np.ndarray, np.ndarray]:
    state = node.getMechanicalState()
    if state is None:
        raise DumpError(f"the body node {node.getPathName()} has no MechanicalObject")
    positions = _array(state, "rest_position", 3)
    if positions.size == 0:
        positions = _array(state, "position", 3)
    tets = None
    for priority in ("Topology", "Loader"):
        for obj in node.objects:
            if priority in obj.getClassName():
                t = _array(obj, "tetrahedra", 4)
                if t.size:
                    tets = t.astype(np.int64)
                    break
        if tets is not None:
            break
    if tets is None:
        raise DumpError(f"the body node {node.getPathName()} has no topology with tetrahedra")
    if positions.shape[0] == 0 or tets.max() >= positions.shape[0]:
        raise DumpError(
            f"the body's MechanicalObject has {positions.shape[0]} points, its tetrahedra index up to {int(tets.max())}"
        )
    return positions, tets


def _fixed(node: Any, positions: np.ndarray, notes: list[str]) -> list[dict]:
    selectors = []
    for obj in _objects(node, FIXED_CLASSES):
        cls = obj.getClassName()
        if _value(obj, "fixAll", False):
            raise DumpError(f"{obj.getPathName()} fixes every point (fixAll): the body could not move")
        if cls.startswith("PartialFixed"):
            directions = np.asarray(_value(obj, "fixedDirections", [1, 1, 1]), dtype=float).ravel()
            if not np.all(directions != 0):
                raise DumpError(
                    f"{obj.getPathName()} fixes only directions {directions.astype(int).tolist()}; softtrack fixes nodes "
                    "in all three directions"
                )
        data = obj.findData("indices")
        if cls == "RestShapeSpringsForceField":
            data = obj.findData("points") if obj.findData("points") is not None else data
            notes.append(
                f"{obj.getPathName()} (springs of stiffness {_value(obj, 'stiffness')}) is taken as a clamp of its points"
            )
        if data is None:
            continue
        indices = np.unique(np.asarray(data.value, dtype=np.int64).ravel())
        if indices.size == 0:
            continue
        boxes = _boxroi_boxes(data, positions, indices)
        if boxes is not None:
            diag = float(np.linalg.norm(np.ptp(positions, axis=0)))
            for box in boxes:
                selectors.append({"box": [box[:3].tolist(), box[3:].tolist()], "tolerance": 1e-9 * diag})
            notes.append(f"fixed nodes: {obj.getPathName()} fed by a BoxROI, written as its box(es) ({indices.size} nodes)")
        else:
            selectors.append({"nodes": indices.tolist()})
            notes.append(f"fixed nodes: {obj.getPathName()} indices ({indices.size} nodes, 0-based, the mesh file's order)")
    if not selectors:
        raise DumpError(f"nothing fixes the body {node.getPathName()} (no {' / '.join(FIXED_CLASSES[:2])} with indices)")
    return selectors


def _boxroi_boxes(data: Any, positions: np.ndarray, indices: np.ndarray) -> np.ndarray | None:
    """The BoxROI boxes behind a linked ``indices`` Data, if they select exactly those nodes."""
    parent = data.getParent() if hasattr(data, "getParent") else None
    if parent is None:
        return None
    owner = parent.getOwner()
    if owner is None or owner.getClassName() != "BoxROI":
        return None
    boxes = _array(owner, "box", 6)
    if boxes.size == 0 or _array(owner, "orientedBox").size:
        return None
    lo = np.minimum(boxes[:, :3], boxes[:, 3:])  # BoxROI swaps inverted corners
    hi = np.maximum(boxes[:, :3], boxes[:, 3:])
    inside = np.zeros(positions.shape[0], dtype=bool)
    for a, b in zip(lo, hi):
        inside |= np.all((positions >= a) & (positions <= b), axis=1)
    if not np.array_equal(np.flatnonzero(inside), indices):
        return None
    return np.hstack([lo, hi])


def _cables(nodes: list[tuple[Any, list[Any]]], body_node: Any, notes: list[str]) -> list[dict]:
    found = [(n, o) for n, _ in nodes for o in _objects(n, CABLE_CLASSES)]
    if not found:
        raise DumpError("no cable in the scene (a " + " or ".join(CABLE_CLASSES) + ")")
    node_names = [_name(n) for n, _ in found]
    raw_names = [
        _name(n) if node_names.count(_name(n)) == 1 or body_node is n else f"{_name(n)}_{_name(o)}"
        for n, o in found
    ]
    cables = []
    bounds_of: dict[str, list[str]] = {}
    for (node, obj), name in zip(found, _unique(_identifier(r) for r in raw_names)):
        state = node.getMechanicalState()
        if state is None:
            raise DumpError(f"{obj.getPathName()}: its node has no MechanicalObject")
        positions = _array(state, "rest_position", 3)
        if positions.size == 0:
            positions = _array(state, "position", 3)
        indices = _indices(obj)
        if indices.size == 0:
            indices = np.zeros(1, dtype=np.int64)  # SoftRobots' default: point 0
        if indices.max() >= positions.shape[0]:
            raise DumpError(f"{obj.getPathName()}: index {int(indices.max())} beyond its {positions.shape[0]} points")
        has_pull_point = bool(_value(obj, "hasPullPoint", True))
        points = positions[indices]
        if has_pull_point:
            points = np.vstack([np.asarray(_value(obj, "pullPoint", [0.0, 0.0, 0.0]), dtype=float).reshape(1, 3), points])
        if points.shape[0] < 2:
            raise DumpError(f"{obj.getPathName()}: a cable needs at least two points (pull point and one index)")
        if node is not body_node and not _has_mapping(node):
            notes.append(f"cable {name}: {node.getPathName()} has no mapping; its points are taken as attached to the body")
        cables.append({"name": name, "points": points.tolist(), "has_pull_point": has_pull_point})
        bounds = [(k, _value(obj, k)) for k in ("minForce", "maxForce") if obj.findData(k) is not None and obj.findData(k).isSet()]
        if bounds:
            bounds_of.setdefault(", ".join(f"{k} = {v}" for k, v in bounds), []).append(name)
    for text, names in bounds_of.items():
        notes.append(
            f"cables {', '.join(names)}: scene {text} (SOFA constraint impulses, force × dt): "
            "set assemble.actuation's tensions yourself"
        )
    return cables


def _markers(nodes: list[tuple[Any, list[Any]]], body_node: Any, cable_nodes: set[str]) -> list[dict]:
    markers = []
    for node, _ in nodes:
        for obj in _objects(node, EFFECTOR_CLASSES):
            state = node.getMechanicalState()
            positions = _array(state, "rest_position", 3) if state is not None else np.zeros((0, 3))
            if positions.size == 0 and state is not None:
                positions = _array(state, "position", 3)
            indices = _indices(obj)
            indices = np.arange(positions.shape[0]) if indices.size == 0 else indices
            for k, i in enumerate(indices):
                suffix = f"_{k}" if indices.size > 1 else ""
                markers.append({"name": _identifier(_name(node)) + suffix, "point": positions[i].tolist()})
    if markers:
        return markers
    for node, _ in nodes:
        if node is body_node or node.getPathName() in cable_nodes or not MARKER_NODE_NAME.search(_name(node)):
            continue
        state = node.getMechanicalState()
        if state is None or not _has_mapping(node):
            continue
        positions = _array(state, "rest_position", 3)
        if positions.size == 0:
            positions = _array(state, "position", 3)
        for k, p in enumerate(positions):
            suffix = f"_{k}" if positions.shape[0] > 1 else ""
            markers.append({"name": _identifier(_name(node)) + suffix, "point": p.tolist()})
    return markers


def _material(node: Any, ff: Any, n_points: int, notes: list[str]) -> dict:
    material = {
        "young_modulus": _uniform(_value(ff, "youngModulus"), f"{ff.getPathName()}.youngModulus"),
        "poisson_ratio": _uniform(_value(ff, "poissonRatio"), f"{ff.getPathName()}.poissonRatio"),
    }
    method = _value(ff, "method")
    if method is not None:
        notes.append(f"{ff.getClassName()} method '{method}': softtrack linearises at rest (the same K as 'small')")
    masses = [o for o in node.objects if o.getClassName() in ("UniformMass", "MeshMatrixMass", "DiagonalMass")]
    if not masses:
        raise DumpError(f"the body {node.getPathName()} has no mass (UniformMass, MeshMatrixMass or DiagonalMass)")
    mass = masses[0]
    total = _value(mass, "totalMass")
    total = None if total is None else float(np.sum(total))
    if mass.getClassName() == "UniformMass":
        if not total:
            total = float(np.sum(_value(mass, "vertexMass", 0.0))) * n_points
        material["total_mass"] = total
        notes.append(
            "UniformMass puts totalMass / N on every node; softtrack keeps its FEM mass with density totalMass / volume"
        )
    elif total:
        material["total_mass"] = total
    else:
        material["density"] = _uniform(_value(mass, "massDensity"), f"{mass.getPathName()}.massDensity")
    return material


def _damping(node: Any, ancestors: list[Any], notes: list[str]) -> dict:
    for holder in [node, *reversed(ancestors)]:
        solvers = [o for o in holder.objects if o.getClassName() == "EulerImplicitSolver"]
        if solvers:
            solver = solvers[0]
            a_m = float(_value(solver, "rayleighMass", 0.0))
            a_k = float(_value(solver, "rayleighStiffness", 0.0))
            if _value(solver, "firstOrder", False):
                notes.append(f"{solver.getPathName()} is first order (quasi-static); its Rayleigh coefficients are kept")
            if a_m == 0.0 and a_k == 0.0:
                notes.append("the scene has no Rayleigh damping: softtrack's damping_ratio default applies")
                return {}
            notes.append(f"damping: {solver.getPathName()} rayleighMass, rayleighStiffness (D = a_M M + a_K K)")
            return {"rayleigh_mass": a_m, "rayleigh_stiffness": a_k}
    notes.append("no EulerImplicitSolver above the body: softtrack's damping_ratio default applies")
    return {}


# --------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------


def _scalar(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        if math.isnan(x):
            return ".nan"
        if math.isinf(x):
            return ".inf" if x > 0 else "-.inf"
        text = repr(x)
        mantissa, _, exponent = text.partition("e")
        if exponent and "." not in mantissa:  # YAML 1.1 reads 1e-06 as a string
            text = f"{mantissa}.0e{exponent}"
        return text
    text = str(value)
    if _PLAIN.fullmatch(text) and text.lower() not in _YAML_WORDS:
        return text
    return json.dumps(text)


#: Strings written without quotes (names, paths, row names); anything else is quoted.
_PLAIN = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-/]*")
#: Words a YAML 1.1 loader reads as booleans or null.
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "y", "n", "null", "none"}


def _is_scalar(value: Any) -> bool:
    return not isinstance(value, (dict, list, tuple))


def _flow(value: list) -> str:
    return "[" + ", ".join(_flow(v) if isinstance(v, (list, tuple)) else _scalar(v) for v in value) + "]"


def to_yaml(data: Any, indent: int = 0) -> list[str]:
    """Block YAML of nested dicts and lists (flow lists for numbers and points), readable by
    any YAML 1.1 or 1.2 loader."""
    pad = "  " * indent
    lines = []
    if isinstance(data, dict):
        for key, value in data.items():
            if _is_scalar(value):
                lines.append(f"{pad}{key}: {_scalar(value)}")
            elif isinstance(value, dict):
                lines.append(f"{pad}{key}:")
                lines.extend(to_yaml(value, indent + 1))
            elif all(_is_scalar(v) for v in value):
                lines.append(f"{pad}{key}: {_flow(value)}")
            else:
                lines.append(f"{pad}{key}:")
                lines.extend(to_yaml(list(value), indent + 1))
    elif isinstance(data, (list, tuple)):
        for item in data:
            if isinstance(item, dict):
                sub = to_yaml(item, indent + 1)
                lines.append(f"{pad}- {sub[0].lstrip()}")
                lines.extend(sub[1:])
            elif isinstance(item, (list, tuple)):
                lines.append(f"{pad}- {_flow(item)}")
            else:
                lines.append(f"{pad}- {_scalar(item)}")
    return lines


def write_vtk(path: Path, points: np.ndarray, tets: np.ndarray, title: str) -> None:
    """Legacy ASCII VTK unstructured grid of tetrahedra (cell type 10), coordinates exact."""
    lines = ["# vtk DataFile Version 2.0", title[:250], "ASCII", "DATASET UNSTRUCTURED_GRID",
             f"POINTS {points.shape[0]} double"]
    lines += [" ".join(repr(float(c)) for c in p) for p in points]
    lines.append(f"CELLS {tets.shape[0]} {5 * tets.shape[0]}")
    lines += ["4 " + " ".join(str(int(i)) for i in t) for t in tets]
    lines.append(f"CELL_TYPES {tets.shape[0]}")
    lines += ["10"] * tets.shape[0]
    _write_atomic(path, "\n".join(lines) + "\n")


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# --------------------------------------------------------------------------------------
# the dump
# --------------------------------------------------------------------------------------


def scene_to_config(
    root: Any,
    *,
    name: str = "robot",
    mesh_file: str = "robot.vtk",
    length_unit: str | None = None,
    mass_unit: str = "kg",
    body: str | None = None,
    markers: dict[str, Sequence[float]] | None = None,
) -> tuple[dict, np.ndarray, np.ndarray, list[str]]:
    """The softtrack config (scene units), the body's points and tetrahedra, and notes.

    Parameters
    ----------
    root : Sofa.Core.Node
        The scene's root, after ``Sofa.Simulation.init(root)``.
    name : str
    mesh_file : str
        The mesh file name the config refers to.
    length_unit : {"m", "cm", "mm"}, optional
        Default: from the gravity's magnitude.
    mass_unit : {"kg", "g"}
    body : str, optional
        Path or name of the body node when the scene has several FEM bodies.
    markers : dict of name -> (x, y, z), optional
        Markers to add before the scene's own (scene units); the first marker is tracked.

    Raises
    ------
    DumpError
    """
    notes: list[str] = []
    nodes = _walk(root)
    body_node, ancestors, ff = _body_node(nodes, body)
    gravity = _value(root, "gravity", [0.0, 0.0, 0.0])
    if length_unit is None:
        length_unit = length_unit_from_gravity(gravity)
    notes.append(f"scene gravity {np.asarray(gravity, dtype=float).tolist()} (not used: the model is linearised "
                 f"about the equilibrium), dt = {_value(root, 'dt')} s")
    positions, tets = _mesh(body_node)
    cables = _cables(nodes, body_node, notes)
    cable_nodes = {n.getPathName() for n, _ in nodes if _objects(n, CABLE_CLASSES)}
    given = [{"name": _identifier(k), "point": [float(x) for x in v]} for k, v in (markers or {}).items()]
    markers = given + _markers(nodes, body_node, cable_nodes)
    if not markers:
        raise DumpError(
            "no effector in the scene: add a PositionEffector, or a mapped MechanicalObject in a node named "
            "'Effector', 'tip' or 'marker', or give markers={'tip': (x, y, z)}"
        )
    cable_names = {c["name"] for c in cables}
    for m, unique in zip(markers, _unique(m["name"] for m in markers)):
        m["name"] = f"{unique}_marker" if unique in cable_names else unique
    first = markers[0]["name"]
    material = _material(body_node, ff, positions.shape[0], notes)
    material.update(_damping(body_node, ancestors, notes))
    if len(cables) < 3:
        notes.append(f"{len(cables)} cable(s) hold at most {len(cables)} tracked output(s): the first "
                     f"{max(1, len(cables))} coordinate(s) of {first} are tracked; choose the ones the cables move "
                     "(assemble.tracked)")
    config = {
        "name": _identifier(name),
        "units": {"length": length_unit, "mass": mass_unit, "time": "s"},
        "mesh": {
            "source": "import",
            "import": {"path": mesh_file},
            "fixed": _fixed(body_node, positions, notes),
            "cables": cables,
            "markers": markers,
        },
        "material": material,
        "assemble": {
            "measured": [f"{first}.x", f"{first}.y", f"{first}.z"] + [c["name"] for c in cables],
            "tracked": [f"{first}.{a}" for a in "xyz"[:max(1, min(3, len(cables)))]],
        },
        "bound": {"marker": first},
        "simulate": {"marker": first},
    }
    return config, positions, tets, notes


def dump_scene(
    root: Any,
    out_dir: str | Path,
    *,
    name: str | None = None,
    length_unit: str | None = None,
    mass_unit: str = "kg",
    body: str | None = None,
    markers: dict[str, Sequence[float]] | None = None,
    source: str = "",
) -> DumpResult:
    """Write ``<out_dir>/<name>.yaml`` and ``<out_dir>/<name>.vtk`` from an initialised scene.

    Parameters
    ----------
    root : Sofa.Core.Node
        After ``Sofa.Simulation.init(root)``.
    out_dir : path
    name : str, optional
        Default: the root node's name, or ``robot``.
    length_unit, mass_unit, body
        See :func:`scene_to_config`.
    markers : dict of name -> (x, y, z), optional
        Markers to add (scene units), e.g. when the scene has no effector.
    source : str
        Where the scene came from, for the header.

    Returns
    -------
    DumpResult

    Raises
    ------
    DumpError
    """
    out_dir = Path(out_dir)
    if name is None:
        root_name = _value(root, "name", None) or root.getName()
        name = str(root_name) if root_name and str(root_name) != "root" else "robot"
    name = _identifier(name)
    mesh_path = out_dir / f"{name}.vtk"
    config, points, tets, notes = scene_to_config(
        root, name=name, mesh_file=mesh_path.name, length_unit=length_unit, mass_unit=mass_unit, body=body,
        markers=markers,
    )
    unit = config["units"]["length"]
    header = [f"# {name}: a SOFA scene's robot, written by softtrack_cli.sofa.dump_scene" + (f" from {source}" if source else ""),
              f"# In the scene's units ({unit}, {config['units']['mass']}, s): forces in "
              f"{config['units']['mass']}·{unit}/s², pressures in {config['units']['mass']}/({unit}·s²).",
              "# Check, then run: softtrack run " + f"{name}.yaml"]
    header += [f"#  - {n}" for n in notes]
    write_vtk(mesh_path, points, tets, f"softtrack dump of {name} ({unit})")
    config_path = out_dir / f"{name}.yaml"
    _write_atomic(config_path, "\n".join(header + to_yaml(config)) + "\n")
    return DumpResult(config_path, mesh_path, config, notes)


def _load_scene(path: Path) -> Any:
    """Build and initialise the scene of a SOFA Python scene file."""
    import importlib.util

    try:
        import Sofa  # noqa: F401
        import Sofa.Core
        import Sofa.Simulation
    except ImportError as exc:
        raise DumpError(
            f"cannot import SOFA's Python bindings ({exc}); run this with the Python SOFA uses "
            "(SofaPython3), e.g. with SOFA's site-packages on PYTHONPATH"
        ) from None
    spec = importlib.util.spec_from_file_location(path.stem, path)
    if spec is None or spec.loader is None:
        raise DumpError(f"{path}: not a Python scene file")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.pop(0)
    if not hasattr(module, "createScene"):
        raise DumpError(f"{path}: no createScene(root) function")
    root = Sofa.Core.Node("root")
    module.createScene(root)
    Sofa.Simulation.init(root)
    return root


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m softtrack_cli.sofa.dump_scene SCENE.py --out DIR``; exit 2 on a bad scene."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m softtrack_cli.sofa.dump_scene", description=__doc__.split("\n\n")[0])
    parser.add_argument("scene", type=Path, help="a SOFA Python scene file with createScene(root)")
    parser.add_argument("--out", type=Path, default=Path("."), help="folder for <name>.yaml and <name>.vtk")
    parser.add_argument("--name", default=None, help="robot name (default: the scene file's stem)")
    parser.add_argument("--length-unit", choices=sorted(GRAVITY_BY_UNIT), default=None,
                        help="the scene's length unit (default: from its gravity)")
    parser.add_argument("--mass-unit", choices=["kg", "g"], default="kg", help="the scene's mass unit (default kg)")
    parser.add_argument("--body", default=None, help="path or name of the body node, when there are several")
    args = parser.parse_args(argv)
    try:
        root = _load_scene(args.scene)
        result = dump_scene(root, args.out, name=args.name or args.scene.stem, length_unit=args.length_unit,
                            mass_unit=args.mass_unit, body=args.body, source=str(args.scene))
    except DumpError as exc:
        print(f"error: {args.scene}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {result.config_path} and {result.mesh_path}")
    for note in result.notes:
        print(f"  - {note}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
