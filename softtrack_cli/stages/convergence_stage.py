"""``softtrack convergence CONFIG``: the convergence report of the model (method.md §2c).

For P1 and P2 at the refinements of the ``convergence`` section, the config's body is meshed
again (trunk: ``refinement`` × factor; box: ``divisions`` × factor) and assembled, and the
lowest natural frequencies and the static displacement of a marker under each cable (at the
pretension plus ``convergence.step`` N on that cable) are computed: a shift-invert Lanczos
solve and one sparse Cholesky factorisation per model, nothing dense. Each quantity gets its
observed order and Richardson estimate per element (:mod:`softtrack_cli.fem.convergence`);
the *reference* (converged) estimate is P2's. An imported or surface mesh is studied as
given: P1 and P2 on it, the P2 value as the reference, no order.

Writes ``convergence.h5`` (docs/artifacts.md) and ``convergence.png``. Not part of
``softtrack run``: ``assemble`` reads the report when it is there and current (same mesh,
material, mass and actuation, same softtrack code) and states the model's error against it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ..config import MeshSection, PipelineConfig
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register


def scaled_mesh_section(section: MeshSection, factor: float) -> MeshSection:
    """The mesh section with its resolution scaled by ``factor`` (trunk, box)."""
    if section.source == "trunk":
        trunk = section.trunk.model_copy(update={"refinement": section.trunk.refinement * factor})
        return section.model_copy(update={"trunk": trunk})
    if section.source == "box":
        divisions = tuple(max(1, int(round(d * factor))) for d in section.box.divisions)
        return section.model_copy(update={"box": section.box.model_copy(update={"divisions": divisions})})
    return section


def _levels(config: PipelineConfig) -> list[tuple[str, float]]:
    conv = config.convergence
    if config.mesh.source in ("import", "surface"):
        return [("P1", 1.0), ("P2", 1.0)]
    return [("P1", f) for f in conv.p1_refinements] + [("P2", f) for f in conv.p2_refinements]


def _model(config: PipelineConfig, base_dir: Path, element: str, factor: float) -> dict[str, Any]:
    """Mesh, assemble and measure one model of the study."""
    from ..fem.build import assemble_structure, cable_tensions
    from ..fem.cables import cable_matrix
    from ..fem.convergence import mesh_size, model_figures
    from ..fem.outputs import marker_rows
    from .mesh_setup import apply_overrides_and_check, check_size, generate_body, size_before_meshing, with_mid_edge_nodes

    conv, mat, asm = config.convergence, config.material, config.assemble
    section = scaled_mesh_section(config.mesh, factor)
    check_size(size_before_meshing(section, element, base_dir), config, section)  # before meshing a level too fine
    start = time.perf_counter()
    raw, file_index = generate_body(section, base_dir)
    body = with_mid_edge_nodes(apply_overrides_and_check(raw, section, file_index), section, file_index)
    names = [mk.name for mk in body.markers]
    if conv.marker not in names:
        raise config_error("convergence -> marker", f"no marker {conv.marker!r}; the body has {names}")
    structure = assemble_structure(
        body, young_modulus=mat.young_modulus, poisson_ratio=mat.poisson_ratio, density=mat.density,
        lumped_mass=asm.mass == "lumped", element=element,
    )
    H, cable_names, _ = cable_matrix(body, structure.free_dofs, structure.interpolation)
    rows = marker_rows(body, structure.free_dofs, structure.interpolation)
    k = rows.markers.index(conv.marker)
    C = rows.matrix[3 * k : 3 * k + 3]

    act = asm.actuation
    try:
        lam0, _, _ = cable_tensions(act.pretension, act.tension_min, act.tension_max, cable_names)
    except ValueError as exc:
        raise config_error("assemble -> actuation", str(exc)) from None
    n_modes = min(conv.n_modes, structure.K.shape[0] - 2)
    figures = model_figures(structure.K, structure.M, H, C, lam0, conv.step, n_modes)
    return {
        "element": element,
        "factor": factor,
        "n_vertices": len(body.nodes),
        "n_nodes": structure.n_nodes,
        "n_dofs": structure.K.shape[0],
        "h": mesh_size(float(body.quality.get("volume_m3", structure.volume)), len(body.tets)),
        "frequencies_hz": figures.frequencies_hz,
        "tip_displacement": figures.tip_displacement,
        "cable_names": cable_names,
        "seconds": time.perf_counter() - start,
    }


def study(config: PipelineConfig, base_dir: Path, progress=None) -> dict[str, Any]:
    """Run the study; returns the payload pieces (see :func:`compute`)."""
    from ..fem.convergence import convergence_estimate

    levels = _levels(config)
    models = []
    for i, (element, factor) in enumerate(levels):
        if progress is not None:
            progress(f"{element} at {factor:g}", i / len(levels))
        models.append(_model(config, base_dir, element, factor))
    n_modes = min(len(m["frequencies_hz"]) for m in models)
    freqs = np.array([m["frequencies_hz"][:n_modes] for m in models])  # (k, modes)
    tip = np.array([np.linalg.norm(m["tip_displacement"], axis=1) for m in models])  # (k, m)
    elements = np.array([m["element"] for m in models])
    h = np.array([m["h"] for m in models])
    extrapolate = config.mesh.source not in ("import", "surface")
    estimates: dict[str, Any] = {}
    for element in ("P1", "P2"):
        sel = np.flatnonzero(elements == element)
        if not extrapolate or sel.size < 2:
            continue
        order = np.argsort(-h[sel])
        sel = sel[order]
        f_est = [convergence_estimate(h[sel], freqs[sel, j], element) for j in range(n_modes)]
        t_est = [convergence_estimate(h[sel], tip[sel, j], element) for j in range(tip.shape[1])]
        estimates[element] = {
            "frequency_order": np.array([e.order for e in f_est]),
            "frequency_order_observed": np.array([int(e.order_observed) for e in f_est]),
            "frequency_estimate_hz": np.array([e.estimate for e in f_est]),
            "tip_order": np.array([e.order for e in t_est]),
            "tip_order_observed": np.array([int(e.order_observed) for e in t_est]),
            "tip_estimate_m": np.array([e.estimate for e in t_est]),
        }
    if "P2" in estimates:
        ref_f, ref_t, how = estimates["P2"]["frequency_estimate_hz"], estimates["P2"]["tip_estimate_m"], "P2 Richardson"
    elif "P1" in estimates:
        ref_f, ref_t, how = estimates["P1"]["frequency_estimate_hz"], estimates["P1"]["tip_estimate_m"], "P1 Richardson"
    else:
        finest = np.flatnonzero(elements == "P2")
        finest = finest[np.argmin(h[finest])] if finest.size else int(np.argmin(h))
        ref_f, ref_t, how = freqs[finest], tip[finest], f"{elements[finest]} on the given mesh (not extrapolated)"
    return {
        "models": models, "frequencies": freqs, "tip": tip, "elements": elements, "h": h,
        "estimates": estimates, "reference_frequencies_hz": np.asarray(ref_f), "reference_tip_m": np.asarray(ref_t),
        "reference_method": how,
    }


def compute(ctx: StageContext) -> StageOutput:
    with ctx.reporter.progress("convergence") as progress:
        result = study(ctx.config, ctx.base_dir, progress)
    models = result["models"]
    freqs, tip = result["frequencies"], result["tip"]
    ref_f, ref_t = result["reference_frequencies_hz"], result["reference_tip_m"]
    payload = {
        "element": [m["element"] for m in models],
        "factor": np.array([m["factor"] for m in models]),
        "n_vertices": np.array([m["n_vertices"] for m in models], dtype=np.int64),
        "n_nodes": np.array([m["n_nodes"] for m in models], dtype=np.int64),
        "n_dofs": np.array([m["n_dofs"] for m in models], dtype=np.int64),
        "h": result["h"],
        "frequencies_hz": freqs,
        "tip_displacement_m": tip,
        "cable_names": list(models[0]["cable_names"]),
        "marker": ctx.config.convergence.marker,
        "step_n": float(ctx.config.convergence.step),
        "estimates": result["estimates"] or {"none": 0},
        "reference": {"frequencies_hz": ref_f, "tip_displacement_m": ref_t, "method": result["reference_method"]},
        "frequency_error": freqs / ref_f[None, :] - 1.0,
        "tip_error": tip / ref_t[None, :] - 1.0,
    }
    timings = {f"{m['element']}_{m['factor']:g}_s": float(m["seconds"]) for m in models}

    def plot() -> Path:
        from ..plots import plot_convergence

        return plot_convergence(ctx.out_dir / "convergence.png", payload)

    def summary(reporter) -> None:
        cables = payload["cable_names"]
        reporter.table(
            f"convergence: {ctx.config.mesh.source}; errors against the {result['reference_method']} estimate",
            ["el.", "ref.", "vertices", "DOFs", "f1 (Hz)", "err", "f2 (Hz)", "err", f"tip {cables[0]} (mm)", "err", "s"],
            [
                [m["element"], f"{m['factor']:g}", m["n_vertices"], m["n_dofs"],
                 f"{freqs[i, 0]:.4f}", f"{100 * payload['frequency_error'][i, 0]:+.2f}%",
                 f"{freqs[i, min(1, freqs.shape[1] - 1)]:.4f}",
                 f"{100 * payload['frequency_error'][i, min(1, freqs.shape[1] - 1)]:+.2f}%",
                 f"{1e3 * tip[i, 0]:.3f}", f"{100 * payload['tip_error'][i, 0]:+.2f}%", f"{m['seconds']:.1f}"]
                for i, m in enumerate(models)
            ],
        )
        rows = []
        for element, est in result["estimates"].items():
            for j in range(freqs.shape[1]):
                rows.append([element, f"f{j + 1}", f"{est['frequency_estimate_hz'][j]:.4f} Hz",
                             f"{est['frequency_order'][j]:.2f}" + ("" if est["frequency_order_observed"][j] else " (theory)")])
            for j, name in enumerate(cables):
                rows.append([element, f"tip, {name}", f"{1e3 * est['tip_estimate_m'][j]:.4f} mm",
                             f"{est['tip_order'][j]:.2f}" + ("" if est["tip_order_observed"][j] else " (theory)")])
        if rows:
            reporter.table("Richardson estimates", ["element", "quantity", "estimate", "order"], rows)
        else:
            reporter.info("convergence: one mesh only (imported or surface): P1 against P2 on it, no extrapolation")

    return StageOutput(payload=payload, summary=summary, side_files=[plot], timings=timings)


def _input_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    from .mesh_setup import input_files as mesh_inputs

    return mesh_inputs(config, base_dir)


register(
    Stage(
        name="convergence",
        help=STAGE_HELP["convergence"],
        sections=lambda config: ("mesh", "material", "assemble", "convergence"),
        upstream=lambda config: (),
        input_files=_input_files,
        compute=compute,
    )
)
