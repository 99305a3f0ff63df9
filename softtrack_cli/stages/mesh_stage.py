"""Stage ``mesh``: the tetrahedral body, its fixed nodes, cables and markers (method.md §1)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..codecs.mesh import body_to_payload
from ..config import MeshSection
from ..mesh.types import BodyMesh
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, register
from .mesh_setup import (apply_overrides_and_check, check_size, generate_body, input_files, size_before_meshing,
                         with_mid_edge_nodes)


def attachment_report(body: BodyMesh) -> dict[str, Any]:
    """Where each cable point and marker is attached (element, barycentric coordinates,
    distance to the body), for the artifact and the summary."""
    from ..mesh.locate import MeshLocator, attach_points

    locator = MeshLocator(body.nodes, body.tets)
    report: dict[str, Any] = {"cables": {}, "markers": {}}
    for cable in body.cables:
        first = 1 if cable.has_pull_point else 0
        att = attach_points(body.nodes, body.tets, cable.points[first:], tolerance=body.attach_tolerance, locator=locator)
        report["cables"][cable.name] = {"tet_index": att.tet_index, "barycentric": att.barycentric, "distance": att.distance}
    for marker in body.markers:
        att = attach_points(body.nodes, body.tets, marker.point[None, :], tolerance=body.attach_tolerance, locator=locator)
        report["markers"][marker.name] = {"tet_index": att.tet_index, "barycentric": att.barycentric, "distance": att.distance}
    return report


def _unit_warning(body: BodyMesh, section: MeshSection, reporter) -> None:
    """A warning when the body's size suggests a wrong length unit (before anything is
    attached to it: a cable in m on a body in mm fails to attach, and this says why)."""
    from ..mesh.quality import PLAUSIBLE_BODY_EXTENT_M, implausible_extent

    extent = implausible_extent(body.nodes)
    if extent is not None:
        lo, hi = PLAUSIBLE_BODY_EXTENT_M
        fix = {"import": "mesh.import.scale (0.001 for a file in mm)", "surface": "mesh.surface.scale (0.001 for a file "
               "in mm)"}.get(section.source, "the config's lengths (units: {length: mm} for a config in mm)")
        reporter.warn(f"mesh: the body is {extent:.4g} m across, outside the {lo:g} to {hi:g} m of soft robots: is "
                      f"the length unit right? check {fix}")


def _sliver_warning(body: BodyMesh, reporter) -> None:
    """A warning about elements flatter than :data:`..mesh.quality.SLIVER_DIHEDRAL_DEG`."""
    from ..mesh.quality import SLIVER_DIHEDRAL_DEG, slivers

    if body.quality.get("min_dihedral_deg", 90.0) < SLIVER_DIHEDRAL_DEG:
        index, angle = slivers(body.nodes, body.tets)
        reporter.warn(f"mesh: {index.size} sliver element(s) with a dihedral angle below {SLIVER_DIHEDRAL_DEG:g}° "
                      f"(the worst: element {int(index[0])}, {angle[0]:.2g}°): nearly flat, they stiffen the model "
                      "locally and worsen its conditioning; remesh (another element_size) or repair the mesh")


def compute(ctx: StageContext) -> StageOutput:
    from ..mesh import budget

    section = ctx.config.mesh
    element = ctx.config.assemble.element
    check_size(size_before_meshing(section, element, ctx.base_dir), ctx.config)
    with ctx.reporter.progress("mesh") as progress:
        progress("generating", 0.1)
        body, file_index = generate_body(section, ctx.base_dir, progress)
        progress("checking", 0.6)
        edges = budget.count_edges(body.tets) if element == "P2" else None
        check_size(budget.model_size(len(body.nodes), element, edges=edges), ctx.config)
        _unit_warning(body, section, ctx.reporter)
        body = apply_overrides_and_check(body, section, file_index)
        _sliver_warning(body, ctx.reporter)
        attachment = attachment_report(body)
        progress("mid-edge nodes", 0.9)
        body = with_mid_edge_nodes(body, section, file_index)

    def export_vtu() -> Path:
        from ..export.mesh_files import export_body

        volume, _attachments = export_body(body, ctx.out_dir / "mesh.vtu")
        return volume

    def export_vtu_p2() -> Path:
        from ..export.mesh_files import atomic_write_mesh, body_to_meshio_quadratic

        return atomic_write_mesh(body_to_meshio_quadratic(body), ctx.out_dir / "mesh_p2.vtu")

    def summary(reporter) -> None:
        q = body.quality
        reporter.info(
            f"mesh: {len(body.nodes)} nodes, {len(body.tets)} tetrahedra, "
            f"{len(body.fixed_nodes)} fixed nodes, {len(body.cables)} cables, "
            f"{len(body.markers)} markers ({body.source}); P2: {len(body.mid_edge.edges)} mid-edge nodes, "
            f"{len(body.mid_edge.fixed)} fixed" + (", curved on the known surface" if body.mid_edge.curved_surface else ", straight edges")
        )
        _report_attachment(reporter, attachment)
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

    return StageOutput(payload=body_to_payload(body, attachment), summary=summary, side_files=[export_vtu, export_vtu_p2])


def _report_attachment(reporter, attachment: dict[str, Any]) -> None:
    """One line per cable or marker with points outside the body: how many, how far."""
    for kind, what in (("cables", "cable"), ("markers", "marker")):
        for name, att in attachment[kind].items():
            d = np.asarray(att["distance"])
            out = d > 0
            if out.any():
                reporter.info(
                    f"mesh: {what} '{name}': {int(out.sum())} of {d.size} points outside the body, "
                    f"{1e3 * d[out].min():.3g} to {1e3 * d[out].max():.3g} mm, attached to their nearest element "
                    "(SOFA BarycentricMapping, extrapolated)"
                )


register(
    Stage(
        name="mesh",
        help=STAGE_HELP["mesh"],
        sections=lambda config: ("mesh",),
        upstream=lambda config: (),
        input_files=input_files,
        compute=compute,
    )
)
