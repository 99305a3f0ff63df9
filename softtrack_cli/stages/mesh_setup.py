"""Meshing the body from the config's ``mesh`` section: what stage ``mesh`` does, and what
stage ``convergence`` does again at each refinement (method.md §1).

The body is generated (trunk, box, surface or imported file), the config's fixed nodes,
cables and markers applied and attached, its size checked against ``limits`` before and after
meshing, and its P2 mid-edge nodes placed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..config import MeshSection, PipelineConfig
from ..errors import InputError
from ..mesh.types import BodyMesh, Cable, Marker
from . import config_error
from .parameters import parameter_keys


def input_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    mesh = config.mesh
    if mesh.source == "import" and mesh.import_ is not None:
        return [_resolve(base_dir, mesh.import_.path)]
    if mesh.source == "surface" and mesh.surface is not None:
        return [_resolve(base_dir, mesh.surface.path)]
    return []


def _resolve(base_dir: Path, path: Path) -> Path:
    return path if path.is_absolute() else base_dir / path


#: The config key of each parameter of the trunk generator (mesh/trunk.py).
TRUNK_KEYS: dict[str, str] = {
    **{name: f"mesh -> trunk -> {name}" for name in ("length", "base_diameter", "tip_diameter", "n_radial",
                                                      "n_sectors", "n_axial", "axial_grading",
                                                      "cable_radius_fraction")},
    "cable_length_fraction": "mesh -> trunk -> cable_end_fraction",
    "cable_angles_deg": "mesh -> trunk -> n_cables",
    "factor": "mesh -> trunk -> refinement",
}

#: The config key of each parameter of the surface mesher (mesh/surface.py).
SURFACE_KEYS: dict[str, str] = {"target_size": "mesh -> surface -> element_size", "scale": "mesh -> surface -> scale"}

#: The config key of each parameter of the mesh importer (mesh/importers.py).
IMPORT_KEYS: dict[str, str] = {"scale": "mesh -> import -> scale"}


def _trunk_params(section: MeshSection):
    from ..mesh.trunk import TrunkParams

    t = section.trunk
    with parameter_keys(TRUNK_KEYS):
        params = TrunkParams(
            length=t.length,
            base_diameter=t.base_diameter,
            tip_diameter=t.tip_diameter,
            cable_angles_deg=tuple(360.0 * k / t.n_cables for k in range(t.n_cables)),
            cable_radius_fraction=t.cable_radius_fraction,
            cable_length_fraction=t.cable_end_fraction,
            n_radial=t.n_radial,
            n_sectors=t.n_sectors,
            n_axial=t.n_axial,
            axial_grading=t.axial_grading,
        )
        return params.refined(t.refinement) if t.refinement != 1.0 else params


def generate_body(section: MeshSection, base_dir: Path, progress=None) -> tuple[BodyMesh, np.ndarray | None]:
    """Build the body described by the ``mesh`` section (before overrides and checks).

    Returns the body and, for an imported file, the file index of each node (``None`` for
    a generated body): SOFA's indices (``FixedConstraint``) count the file's points.
    """
    if section.source == "trunk":
        from ..mesh.trunk import trunk_mesh

        return trunk_mesh(_trunk_params(section), progress=progress), None
    if section.source == "box":
        from ..mesh.box import beam_body

        b = section.box
        return beam_body(b.length, b.width, b.height, tuple(b.divisions), n_cables=b.n_cables), None
    if section.source == "import":
        from ..mesh.importers import read_tet_mesh

        with parameter_keys(IMPORT_KEYS):
            nodes, tets, kept = read_tet_mesh(
                _resolve(base_dir, section.import_.path), scale=section.import_.scale, return_kept=True
            )
        body = BodyMesh(nodes=nodes, tets=tets, fixed_nodes=np.zeros(0, np.int64), cables=(), markers=(), source=f"import {section.import_.path}")
        return body, kept
    from ..mesh.surface import mesh_surface_file

    s = section.surface
    with parameter_keys(SURFACE_KEYS):
        nodes, tets = mesh_surface_file(_resolve(base_dir, s.path), s.element_size, scale=s.scale, progress=progress)
    return BodyMesh(nodes=nodes, tets=tets, fixed_nodes=np.zeros(0, np.int64), cables=(), markers=(), source=f"surface {s.path}"), None


def _file_indices(indices: list[int], file_index: np.ndarray | None) -> np.ndarray:
    """Node indices given in the mesh file's numbering, as mesh node indices.

    Raises
    ------
    InputError
        An index beyond the file's points, or of a point that no tetrahedron uses (dropped
        on import).
    """
    idx = np.asarray(indices, dtype=np.int64)
    if file_index is None:
        return idx
    n_file = int(file_index.max()) + 1 if file_index.size else 0
    to_mesh = np.full(max(n_file, int(idx.max(initial=-1)) + 1), -1, dtype=np.int64)
    to_mesh[file_index] = np.arange(file_index.size)
    mapped = to_mesh[idx]
    bad = np.flatnonzero(mapped < 0)
    if bad.size:
        raise InputError(
            f"node {int(idx[bad[0]])} of the mesh file belongs to no tetrahedron (or is beyond its "
            f"{n_file} points), so it is not part of the body; {bad.size} of {idx.size} indices are such"
        )
    return mapped


def _selectors(section: MeshSection, nodes: np.ndarray,
               file_index: np.ndarray | None = None) -> list[tuple[Any, np.ndarray]]:
    """Each fixed-node selector of the config with the vertices it fixes."""
    from ..mesh import select

    chosen = []
    for i, sel in enumerate(section.fixed or []):
        where = f"mesh -> fixed[{i}]"
        name = f"fixed[{i}]"
        try:
            if sel.box is not None:
                selector = select.BoxSelector(lower=sel.box[0], upper=sel.box[1], tol=sel.tolerance, name=name)
            elif sel.plane is not None:
                selector = select.PlaneSelector(point=sel.plane[0], normal=sel.plane[1], tol=sel.tolerance, name=name)
            elif sel.points is not None:
                selector = select.PointsSelector(points=np.asarray(sel.points, dtype=float), tol=sel.tolerance, name=name)
            else:
                indices = _file_indices(sel.nodes, file_index)
                selector = select.IndexSelector(indices=indices, name=name)
            idx = selector.select(nodes)
        except InputError as exc:
            raise config_error(where, str(exc)) from None
        chosen.append((selector, np.asarray(idx, dtype=np.int64)))
    return chosen


def _select_fixed(section: MeshSection, nodes: np.ndarray, file_index: np.ndarray | None = None) -> np.ndarray:
    return np.unique(np.concatenate([idx for _, idx in _selectors(section, nodes, file_index)]))


def _edge_clamps(section: MeshSection, nodes: np.ndarray, file_index: np.ndarray | None = None) -> list:
    """The mid-edge rule of each config selector (:mod:`softtrack_cli.mesh.quadratic`): a box or
    a plane fixes a mid-edge node in its region whose two ends it fixes; an index or points
    selector, one whose two ends it fixes."""
    from ..mesh import select
    from ..mesh.quadratic import EdgeClamp

    def box_region(sel):
        lo, hi, tol = np.asarray(sel.lower, float), np.asarray(sel.upper, float), float(sel.tol)
        return lambda pts: np.all((pts >= lo - tol) & (pts <= hi + tol), axis=1)

    def plane_region(sel):
        p, n, tol = np.asarray(sel.point, float), np.asarray(sel.normal, float), float(sel.tol)
        n = n / np.linalg.norm(n)
        return lambda pts: np.abs((pts - p) @ n) <= tol

    clamps = []
    for selector, idx in _selectors(section, nodes, file_index):
        region = None
        if isinstance(selector, select.BoxSelector):
            region = box_region(selector)
        elif isinstance(selector, select.PlaneSelector):
            region = plane_region(selector)
        clamps.append(EdgeClamp(idx, region))
    return clamps


def with_mid_edge_nodes(body: BodyMesh, section: MeshSection, file_index: np.ndarray | None = None) -> BodyMesh:
    """The checked body with its mid-edge nodes (P2 geometry): on the generator's known surface
    (the trunk's frustum), straight elsewhere; fixed by the rule of :mod:`..mesh.quadratic`."""
    from dataclasses import replace

    from ..mesh.quadratic import mid_edge_nodes

    if section.fixed is None and body.mid_edge is not None:
        return body  # the generator's own (its edges do not depend on the elements' orientation)
    surface = None
    if section.source == "trunk":
        from ..mesh.trunk import Frustum

        surface = Frustum(_trunk_params(section))
    clamps = _edge_clamps(section, body.nodes, file_index) if section.fixed is not None else None
    return replace(body, mid_edge=mid_edge_nodes(body.nodes, body.tets, body.fixed_nodes, surface=surface, clamps=clamps))


def apply_overrides_and_check(body: BodyMesh, section: MeshSection, file_index: np.ndarray | None = None) -> BodyMesh:
    """Apply the config's fixed/cables/markers, check the mesh, and attach every point.

    Cable points and markers are attached as SOFA's ``BarycentricMapping`` attaches them
    (:func:`..mesh.locate.attach_points`): a point outside the body goes to its nearest
    element, up to ``mesh.attach_tolerance``.

    Raises
    ------
    InputError
        A bad mesh (degenerate, disconnected, inverted when re-orientation is off).
    ConfigError
        A cable or marker point farther outside the body than the tolerance (with its
        distance), or a fixed selector that matches nothing, located by its key path.
    """
    from ..mesh.locate import AttachmentError, MeshLocator, attach_points
    from ..mesh.quality import check_mesh

    tets, quality = check_mesh(body.nodes, body.tets, reorient=section.reorient, where=f"mesh ({body.source})")
    source = body.source.split()[0]
    nodes = body.nodes
    fixed = _select_fixed(section, nodes, file_index) if section.fixed is not None else body.fixed_nodes
    cables = (
        tuple(Cable(c.name, np.asarray(c.points, dtype=float), c.has_pull_point) for c in section.cables)
        if section.cables is not None
        else body.cables
    )
    markers = (
        tuple(Marker(mk.name, np.asarray(mk.point, dtype=float)) for mk in section.markers)
        if section.markers is not None
        else body.markers
    )
    if len(fixed) == 0:
        raise config_error("mesh -> fixed", "no node is fixed: the body would float freely")
    names = [c.name for c in cables]
    if len(set(names)) != len(names):
        raise config_error("mesh -> cables", f"cable names must be unique, got {names}")
    locator = MeshLocator(nodes, tets)
    tol = section.attach_tolerance
    for i, cable in enumerate(cables):
        first = 1 if cable.has_pull_point else 0
        try:
            attach_points(
                nodes, tets, cable.points[first:], tolerance=tol, label=f"cable '{cable.name}' point",
                locator=locator, index_offset=first,
            )
        except AttachmentError as exc:
            raise config_error(f"mesh -> cables[{i}] -> points[{exc.index}]", str(exc)) from None
    for i, marker in enumerate(markers):
        try:
            attach_points(nodes, tets, marker.point[None, :], tolerance=tol, label=f"marker '{marker.name}'", locator=locator)
        except AttachmentError as exc:
            raise config_error(f"mesh -> markers[{i}] -> point", str(exc)) from None
    return BodyMesh(
        nodes=nodes, tets=tets, fixed_nodes=fixed, cables=cables, markers=markers, quality=quality, source=source,
        attach_tolerance=tol, mid_edge=body.mid_edge if section.fixed is None else None,
    )


def _size_key(section: MeshSection) -> str:
    """The config key that sets the size of the mesh."""
    return {"trunk": "mesh -> trunk -> refinement", "box": "mesh -> box -> divisions",
            "surface": "mesh -> surface -> element_size", "import": "mesh -> import -> path"}[section.source]


def size_before_meshing(section: MeshSection, element: str, base_dir: Path):
    """The model's size from the ``mesh`` section, before meshing: exact vertices for the
    generators, estimated from the volume for a surface (:mod:`..mesh.budget`); None for an
    imported mesh (counted once read)."""
    from ..mesh import budget

    if section.source == "trunk":
        return budget.model_size(_trunk_params(section).n_nodes, element)
    if section.source == "box":
        return budget.model_size(budget.box_vertices(section.box.divisions), element)
    if section.source == "surface":
        from ..mesh.surface import load_surface

        s = section.surface
        surface = load_surface(_resolve(base_dir, s.path), s.scale)
        return budget.model_size(budget.surface_vertices(surface.volume, s.element_size), element, vertices_exact=False)
    return None


def check_size(size, config: PipelineConfig, section: MeshSection | None = None) -> None:
    """Refuse a model above ``limits.max_nodes`` or whose estimated memory is above
    ``limits.max_memory_gb`` (default: the machine's memory), located at the key that sets
    its size.

    Raises
    ------
    ConfigError
    """
    from ..mesh import budget

    if size is None:
        return
    section = config.mesh if section is None else section
    limits = config.limits
    key = _size_key(section)
    about = "" if size.exact else "about "
    what = f"{about}{size.nodes:,} finite-element nodes" + (
        f" ({size.vertices:,} vertices, plus one per edge for P2)" if size.nodes > size.vertices else "")
    if size.nodes > limits.max_nodes:
        raise config_error(key, f"this mesh makes {what}, above limits.max_nodes = {limits.max_nodes:,}; coarsen "
                           "the mesh, or raise limits.max_nodes if this machine can take it (refused before meshing)")
    ceiling = (limits.max_memory_gb * 1e9 if limits.max_memory_gb is not None else budget.physical_memory_bytes())
    if ceiling is not None and size.memory_bytes > ceiling:
        source = "limits.max_memory_gb" if limits.max_memory_gb is not None else "this machine's memory"
        raise config_error(key, f"this mesh makes {what}, whose stages need about {size.memory_bytes / 1e9:.3g} GB of "
                           f"memory, more than {source} ({ceiling / 1e9:.3g} GB); coarsen the mesh (or set "
                           "limits.max_memory_gb; refused before meshing)")
