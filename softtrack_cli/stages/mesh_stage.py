"""Stage ``mesh``: the tetrahedral body, its fixed nodes, cables and markers (method.md §1)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..config import MeshSection, PipelineConfig
from ..errors import InputError
from ..mesh.types import BodyMesh, Cable, Marker
from . import Stage, StageContext, StageOutput, config_error, register


def _input_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    mesh = config.mesh
    if mesh.source == "import" and mesh.import_ is not None:
        return [_resolve(base_dir, mesh.import_.path)]
    if mesh.source == "surface" and mesh.surface is not None:
        return [_resolve(base_dir, mesh.surface.path)]
    return []


def _resolve(base_dir: Path, path: Path) -> Path:
    return path if path.is_absolute() else base_dir / path


def _trunk_params(section: MeshSection):
    from ..mesh.trunk import TrunkParams

    t = section.trunk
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


def generate_body(section: MeshSection, base_dir: Path, progress=None) -> BodyMesh:
    """Build the body described by the ``mesh`` section (before overrides and checks)."""
    if section.source == "trunk":
        from ..mesh.trunk import trunk_mesh

        return trunk_mesh(_trunk_params(section), progress=progress)
    if section.source == "box":
        from ..mesh.box import beam_body

        b = section.box
        return beam_body(b.length, b.width, b.height, tuple(b.divisions), n_cables=b.n_cables)
    if section.source == "import":
        from ..mesh.importers import read_tet_mesh

        nodes, tets = read_tet_mesh(_resolve(base_dir, section.import_.path), scale=section.import_.scale)
        return BodyMesh(nodes=nodes, tets=tets, fixed_nodes=np.zeros(0, np.int64), cables=(), markers=(), source=f"import {section.import_.path}")
    from ..mesh.surface import mesh_surface_file

    s = section.surface
    nodes, tets = mesh_surface_file(_resolve(base_dir, s.path), s.element_size, scale=s.scale, progress=progress)
    return BodyMesh(nodes=nodes, tets=tets, fixed_nodes=np.zeros(0, np.int64), cables=(), markers=(), source=f"surface {s.path}")


def _selectors(section: MeshSection, nodes: np.ndarray) -> list[tuple[Any, np.ndarray]]:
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
                selector = select.IndexSelector(indices=np.asarray(sel.nodes, dtype=np.int64), name=name)
            idx = selector.select(nodes)
        except InputError as exc:
            raise config_error(where, str(exc)) from None
        chosen.append((selector, np.asarray(idx, dtype=np.int64)))
    return chosen


def _select_fixed(section: MeshSection, nodes: np.ndarray) -> np.ndarray:
    return np.unique(np.concatenate([idx for _, idx in _selectors(section, nodes)]))


def _edge_clamps(section: MeshSection, nodes: np.ndarray) -> list:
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
    for selector, idx in _selectors(section, nodes):
        region = None
        if isinstance(selector, select.BoxSelector):
            region = box_region(selector)
        elif isinstance(selector, select.PlaneSelector):
            region = plane_region(selector)
        clamps.append(EdgeClamp(idx, region))
    return clamps


def with_mid_edge_nodes(body: BodyMesh, section: MeshSection) -> BodyMesh:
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
    clamps = _edge_clamps(section, body.nodes) if section.fixed is not None else None
    return replace(body, mid_edge=mid_edge_nodes(body.nodes, body.tets, body.fixed_nodes, surface=surface, clamps=clamps))


def apply_overrides_and_check(body: BodyMesh, section: MeshSection) -> BodyMesh:
    """Apply the config's fixed/cables/markers, check the mesh, and locate every point.

    Raises
    ------
    InputError
        A bad mesh (degenerate, disconnected, inverted when re-orientation is off).
    ConfigError
        A cable or marker point outside the body, or a fixed selector that matches nothing,
        located by its key path.
    """
    from ..mesh.locate import points_inside
    from ..mesh.quality import check_mesh

    tets, quality = check_mesh(body.nodes, body.tets, reorient=section.reorient, where=f"mesh ({body.source})")
    source = body.source.split()[0]
    nodes = body.nodes
    fixed = _select_fixed(section, nodes) if section.fixed is not None else body.fixed_nodes
    cables = (
        tuple(Cable(c.name, np.asarray(c.points, dtype=float)) for c in section.cables)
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
    for i, cable in enumerate(cables):
        inside = points_inside(nodes, tets, cable.points[1:])
        if not np.all(inside):
            j = int(np.flatnonzero(~inside)[0]) + 1
            raise config_error(
                f"mesh -> cables[{i}] -> points[{j}]",
                f"cable '{cable.name}' point {cable.points[j].tolist()} m is outside the body "
                "(only the pulling point, points[0], may lie outside)",
            )
    for i, marker in enumerate(markers):
        if not points_inside(nodes, tets, marker.point[None, :])[0]:
            raise config_error(
                f"mesh -> markers[{i}] -> point",
                f"marker '{marker.name}' at {marker.point.tolist()} m is outside the body",
            )
    return BodyMesh(nodes=nodes, tets=tets, fixed_nodes=fixed, cables=cables, markers=markers, quality=quality,
                    source=source, mid_edge=body.mid_edge if section.fixed is None else None)


def body_to_payload(body: BodyMesh) -> dict[str, Any]:
    """The ``mesh`` artifact payload (layout in docs/artifacts.md)."""
    extra: dict[str, Any] = {}
    if body.mid_edge is not None:
        me = body.mid_edge
        extra["mid_edge"] = {
            "edges": np.asarray(me.edges, dtype=np.int64),
            "points": np.asarray(me.points, dtype=np.float64),
            "fixed": np.asarray(me.fixed, dtype=np.int64),
            "curved_surface": int(me.curved_surface),
        }
    return extra | {
        "nodes": np.asarray(body.nodes, dtype=np.float64),
        "tets": np.asarray(body.tets, dtype=np.int64),
        "fixed_nodes": np.asarray(body.fixed_nodes, dtype=np.int64),
        "cable_names": [c.name for c in body.cables] or ["__none__"],
        "cables": {c.name: np.asarray(c.points, dtype=np.float64) for c in body.cables},
        "marker_names": [m.name for m in body.markers] or ["__none__"],
        "markers": {m.name: np.asarray(m.point, dtype=np.float64) for m in body.markers},
        "quality": {k: float(v) for k, v in body.quality.items()},
        "source": body.source,
    }


def body_from_artifact(artifact) -> BodyMesh:
    """Rebuild a BodyMesh from a ``mesh`` artifact."""
    from ..mesh.quadratic import MidEdgeNodes

    data = artifact.read_all()
    cable_names = [n for n in data["cable_names"] if n != "__none__"]
    marker_names = [n for n in data["marker_names"] if n != "__none__"]
    me = data.get("mid_edge")
    mid_edge = None
    if me is not None:
        mid_edge = MidEdgeNodes(
            edges=np.asarray(me["edges"], dtype=np.int64), points=np.asarray(me["points"], dtype=float),
            fixed=np.asarray(me["fixed"], dtype=np.int64), curved_surface=bool(int(me["curved_surface"])),
        )
    return BodyMesh(
        nodes=data["nodes"],
        tets=data["tets"],
        fixed_nodes=data["fixed_nodes"],
        cables=tuple(Cable(n, data["cables"][n]) for n in cable_names),
        markers=tuple(Marker(n, data["markers"][n]) for n in marker_names),
        quality=dict(data.get("quality", {})),
        source=str(data["source"]),
        mid_edge=mid_edge,
    )


def compute(ctx: StageContext) -> StageOutput:
    section = ctx.config.mesh
    with ctx.reporter.progress("mesh") as progress:
        progress("generating", 0.1)
        body = generate_body(section, ctx.base_dir, progress)
        progress("checking", 0.6)
        checked = apply_overrides_and_check(body, section)
        progress("mid-edge nodes", 0.9)
        body = with_mid_edge_nodes(checked, section)

    def export_vtu() -> Path:
        from ..mesh.export import export_body

        volume, _attachments = export_body(body, ctx.out_dir / "mesh.vtu")
        return volume

    def export_vtu_p2() -> Path:
        from ..mesh.export import atomic_write_mesh, body_to_meshio_quadratic

        return atomic_write_mesh(body_to_meshio_quadratic(body), ctx.out_dir / "mesh_p2.vtu")

    def summary(reporter) -> None:
        q = body.quality
        reporter.info(
            f"mesh: {len(body.nodes)} nodes, {len(body.tets)} tetrahedra, "
            f"{len(body.fixed_nodes)} fixed nodes, {len(body.cables)} cables, "
            f"{len(body.markers)} markers ({body.source}); P2: {len(body.mid_edge.edges)} mid-edge nodes, "
            f"{len(body.mid_edge.fixed)} fixed" + (", curved on the known surface" if body.mid_edge.curved_surface else ", straight edges")
        )
        reporter.table(
            "mesh quality",
            ["volume (cm³)", "min dihedral (°)", "max dihedral (°)", "min radius ratio", "mean radius ratio"],
            [[
                f"{q.get('volume_m3', float('nan')) * 1e6:.3f}",
                f"{q.get('min_dihedral_deg', float('nan')):.1f}",
                f"{q.get('max_dihedral_deg', float('nan')):.1f}",
                f"{q.get('min_radius_ratio', float('nan')):.3f}",
                f"{q.get('mean_radius_ratio', float('nan')):.3f}",
            ]],
        )

    return StageOutput(payload=body_to_payload(body), summary=summary, side_files=[export_vtu, export_vtu_p2])


register(
    Stage(
        name="mesh",
        help="Tetrahedral mesh of the body, with fixed nodes, cables and output markers.",
        sections=lambda config: ("mesh",),
        upstream=lambda config: (),
        input_files=_input_files,
        compute=compute,
    )
)
