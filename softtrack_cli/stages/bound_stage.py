"""Stage ``bound``: the modelling-error bound η over the workspace (method.md §4, (57)–(58))."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..config import PipelineConfig
from ..reduction.types import ReducedModel
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register


def reduced_from_artifact(artifact) -> ReducedModel:
    """Rebuild the ReducedModel from a ``reduce`` artifact."""
    d = artifact.read_all()
    A_cont = d["A_cont"] if np.size(d["A_cont"]) else None
    B_cont = d["B_cont"] if np.size(d["B_cont"]) else None
    return ReducedModel(
        A=d["A"], B=d["B"], C_m=d["C_m"], C_t=d["C_t"], V=d["V"], W=d["W"], h=float(d["h"]),
        method=str(d["method"]), design=str(d["design"]), A_cont=A_cont, B_cont=B_cont,
        info=json.loads(d["info_json"]),
    )


def impulse_payload(prefix) -> dict[str, Any]:
    """An :class:`~softtrack_cli.simulate.plant.ImpulsePrefix` as artifact entries."""
    return {"markov": prefix.markov, "energy": prefix.energy, "state": prefix.state.to_vector(),
            "substeps": int(prefix.substeps), "rho_inf": float(prefix.rho_inf)}


def impulse_from_artifact(artifact):
    """The cable columns' impulse response a ``bound`` artifact stores, or None (method
    ``direct``, or the design model as the plant).

    Returns
    -------
    ImpulsePrefix or None
    """
    from ..simulate.plant import ImpulsePrefix, PlantState

    if "cable_impulse" not in artifact.keys():
        return None
    d = artifact.read("cable_impulse")
    markov = np.asarray(d["markov"], float)
    state = np.asarray(d["state"], float)
    return ImpulsePrefix(markov=markov, energy=np.asarray(d["energy"], float),
                         state=PlantState.from_vector(np.asfortranarray(state), state.shape[0] // 3),
                         substeps=int(d["substeps"]), rho_inf=float(d["rho_inf"]))


def _upstream(config: PipelineConfig) -> tuple[str, ...]:
    base = ("assemble", "reduce")
    return base + (("mesh",) if config.assemble.source == "mesh" else ())


def compute(ctx: StageContext) -> StageOutput:
    from ..bound.residual import modelling_error_bound, simulate_projected
    from ..bound.sampling import TensionBox, workspace_inputs
    from ..bound.workspace import tip_workspace
    from ..simulate.plant import ParameterError
    from .assemble_stage import mechanical_from_artifact

    section, plant_cfg = ctx.config.bound, ctx.config.plant
    mech, h, scheme = mechanical_from_artifact(ctx.inputs["assemble"])
    reduced = reduced_from_artifact(ctx.inputs["reduce"])
    if section.body_length is not None:
        body_length = section.body_length
    elif "mesh" in ctx.inputs:
        nodes = ctx.inputs["mesh"].read("nodes")
        body_length = float(np.max(nodes.max(axis=0) - nodes.min(axis=0)))
    else:
        raise config_error("bound -> body_length", "required when the model comes from files (no mesh)")
    if section.f_max is not None and section.f_max > 0.5 / h:
        raise config_error("bound -> f_max", f"above the Nyquist frequency {0.5 / h:g} Hz of assemble.h")
    box = TensionBox(mech.tension_min, mech.tension_max, mech.pretension)
    with ctx.reporter.progress("bound") as progress:
        try:
            excitation = workspace_inputs(
                box, h, section.duration, corners=section.corners, max_corners=section.max_corners,
                n_random=section.n_random, hold_time=section.hold_time, n_chirp=section.n_chirp,
                f_min=section.f_min, f_max=section.f_max, seed=section.seed,
            )
            simulator = _simulator(ctx.config, mech, h, scheme)
        except ParameterError as exc:
            raise config_error(f"bound -> {exc.parameter}", str(exc)) from None
        progress("simulating", 0.1)
        try:
            projected = simulate_projected(
                simulator, excitation.inputs, reduced, mech.C_m, mech.C_t, method=section.method,
                progress=lambda msg, f: progress(msg, 0.1 + 0.75 * f),
            )
        finally:
            if hasattr(simulator, "close"):
                simulator.close()  # the accurate plant's worker threads, if it started any
        progress("η and c", 0.9)
        bound = modelling_error_bound(projected, reduced, level_margin=section.level_margin)
        vertices = _box_bounds(ctx, mech, reduced, excitation.inputs, lambda msg, f: progress(msg, 0.9 + 0.09 * f))
        try:
            ws = tip_workspace(mech.K, mech.H, mech.C_m, mech.measured_names, excitation.inputs, body_length,
                               marker=section.marker, trajectory_outputs=projected.measured, box=box)
        except (KeyError, ValueError) as exc:
            raise config_error("bound -> marker", str(exc)) from None

    # the η and c the certificate rests on: over the material box when there is one (method.md §4b)
    eta, level, rests_on = _box_eta(bound, vertices)
    payload: dict[str, Any] = {
        "eta": eta,
        "max_state_norm": float(bound.max_state_norm),
        "max_reduced_state_norm": float(bound.max_reduced_state_norm),
        "workspace_level": level,
        "eta_rests_on": rests_on,
        "level_margin": float(bound.level_margin),
        "B_perp": bound.complement,
        "b_singular_values": np.asarray(bound.b_singular_values),
        "d_u": {"max": np.asarray(bound.d_u_max), "rms": np.asarray(bound.d_u_rms),
                "norm_max": float(bound.d_u_norm_max), "variation_max": np.asarray(bound.d_u_variation_max),
                "variation_rms": np.asarray(bound.d_u_variation_rms)},
        "output_error": {"measured_abs": float(bound.measured_error_abs), "measured_rel": float(bound.measured_error_rel),
                         "tracked_abs": float(bound.tracked_error_abs), "tracked_rel": float(bound.tracked_error_rel)},
        "eps_norm_series": bound.eps_norm_series, "series_time": bound.series_time,
        "n_trajectories": int(bound.n_trajectories), "n_steps": int(bound.n_steps),
        "plant": section.plant, "substeps": int(plant_cfg.substeps), "rho_inf": float(plant_cfg.rho_inf),
        "workspace": {
            "marker": ws.marker, "static_points": ws.static_points, "trajectory_points": ws.trajectory_points,
            "extent_cm": np.asarray(ws.extent_cm), "radius_m": float(ws.radius),
            "static_radius_m": float(ws.static_radius), "radius_fraction": float(ws.radius_fraction),
            "static_radius_fraction": float(ws.static_radius_fraction), "body_length_m": float(body_length),
            "corner_radius_m": float(ws.corner_radius) if ws.corner_radius is not None else float("nan"),
        },
    }
    if vertices:
        payload["material_box"] = _box_payload(ctx.config, bound, vertices)
    if projected.impulse is not None:
        # the cable columns' impulse response on the accurate plant: stage simulate continues it
        payload["cable_impulse"] = impulse_payload(projected.impulse)

    def plots() -> Path:
        from ..plots import plot_eps_series, plot_workspace

        plot_workspace(ctx.out_dir / "bound_workspace.png", ws)
        return plot_eps_series(ctx.out_dir / "bound_eps.png", bound.series_time, bound.eps_norm_series, bound.eta)

    def write_yaml() -> Path:
        return _write_bound_yaml(ctx.out_dir / "bound.yaml", payload)

    def summary(reporter) -> None:
        reporter.info(
            f"bound: {bound.n_trajectories} trajectories × {bound.n_steps} steps on the "
            f"{'accurate plant (generalised-α, %d substeps, ρ∞ = %g)' % (plant_cfg.substeps, plant_cfg.rho_inf) if section.plant == 'accurate' else 'backward-Euler design model'}"
        )
        reporter.table(
            "modelling error (57)–(58)",
            ["η = max‖ε‖", "max‖x‖", "max‖x_r‖", "c", "output error (measured)", "output error (tracked)"],
            [[f"{bound.eta:.4g}", f"{bound.max_state_norm:.4g}", f"{bound.max_reduced_state_norm:.4g}",
              f"{bound.workspace_level:.4g}", f"{100 * bound.measured_error_rel:.3g} %", f"{100 * bound.tracked_error_rel:.3g} %"]],
        )
        reporter.info(
            f"bound: d_u max {bound.d_u_norm_max:.4g} N, variation RMS per cable "
            + ", ".join(f"{v:.3g}" for v in np.atleast_1d(bound.d_u_variation_rms))
            + f" N (σ(B_r) = {', '.join(f'{s:.3g}' for s in bound.b_singular_values)})"
        )
        ext = ", ".join(f"{e:.2f}" for e in ws.extent_cm)
        reporter.info(
            f"bound: {ws.marker} workspace extent ({ext}) cm in x, y, z; radius {100 * ws.radius:.2f} cm around rest "
            f"along trajectories = {100 * ws.radius_fraction:.1f} % of the {100 * body_length:.1f} cm body; "
            f"quasi-static {100 * ws.static_radius_fraction * body_length:.2f} cm = {100 * ws.static_radius_fraction:.1f} %"
        )
        if vertices:
            _box_summary(reporter, payload)

    return StageOutput(payload=payload, summary=summary, side_files=[plots, write_yaml])


def _simulator(config: PipelineConfig, mech, h: float, scheme: str):
    """The plant ``bound.plant`` names, for the model ``mech``.

    Raises
    ------
    ParameterError
        A bad plant parameter (``substeps``, ``rho_inf``).
    """
    from ..model.descriptor import DescriptorModel, DiscreteSystem
    from ..simulate.plant import AccuratePlant

    if config.bound.plant == "accurate":
        return AccuratePlant.from_mechanical(mech, h, substeps=config.plant.substeps, rho_inf=config.plant.rho_inf)
    return DiscreteSystem(DescriptorModel.from_mechanical(mech, h, scheme))


def _box_bounds(ctx: StageContext, mech, reduced: ReducedModel, inputs: np.ndarray, progress) -> list[dict]:
    """η and c at every vertex of ``material.uncertainty`` (none without it): the vertex's model
    on the plant ``bound.plant``, the same excitations, the nominal reduced model."""
    from ..bound.residual import modelling_error_bound, simulate_projected
    from ..simulate.plant import ParameterError
    from .material_box import vertex_models

    section = ctx.config.bound
    out = []
    models = vertex_models(ctx.config, ctx.base_dir, ctx.out_dir, ctx.reporter, mech)
    for j, vm in enumerate(models):
        progress(f"material box: vertex {vm['vertex'].name}", j / len(models))
        try:
            simulator = _simulator(ctx.config, vm["mech"], vm["h"], vm["scheme"])
        except ParameterError as exc:
            raise config_error(f"bound -> {exc.parameter}", str(exc)) from None
        try:
            projected = simulate_projected(simulator, inputs, reduced, vm["mech"].C_m, vm["mech"].C_t,
                                           method=section.method)
        finally:
            if hasattr(simulator, "close"):
                simulator.close()
        bound = modelling_error_bound(projected, reduced, level_margin=section.level_margin)
        out.append({"vertex": vm["vertex"], "content_hash": vm["content_hash"], "bound": bound})
    return out


def _box_eta(bound, vertices: list[dict]) -> tuple[float, float, str]:
    """η and c the certificate rests on: the nominal model's, or over the box the largest η
    and the smallest c (the level where every vertex was sampled), with a sentence saying so."""
    if not vertices:
        return float(bound.eta), float(bound.workspace_level), "the nominal model"
    etas = [float(bound.eta)] + [float(v["bound"].eta) for v in vertices]
    levels = [float(bound.workspace_level)] + [float(v["bound"].workspace_level) for v in vertices]
    names = ["nominal"] + [v["vertex"].name for v in vertices]
    return (max(etas), min(levels),
            f"the material box: η is the largest over the nominal model and the {len(vertices)} vertices "
            f"({names[int(np.argmax(etas))]}), c the smallest ({names[int(np.argmin(levels))]})")


def _box_payload(config: PipelineConfig, bound, vertices: list[dict]) -> dict[str, Any]:
    from .material_box import material_box

    return {
        "box": material_box(config).describe(),
        "nominal": {"eta": float(bound.eta), "workspace_level": float(bound.workspace_level)},
        "vertices": {
            v["vertex"].name: {
                "label": v["vertex"].label,
                "factors": {p: v["vertex"].factor(p) for p, _ in v["vertex"].offsets},
                "eta": float(v["bound"].eta), "workspace_level": float(v["bound"].workspace_level),
                "max_reduced_state_norm": float(v["bound"].max_reduced_state_norm),
                "output_error_tracked_rel": float(v["bound"].tracked_error_rel),
                "content_hash": v["content_hash"],
            }
            for v in vertices
        },
    }


def _box_summary(reporter, payload: dict[str, Any]) -> None:
    box = payload["material_box"]
    rows = [["nominal", "—", f"{box['nominal']['eta']:.4g}", f"{box['nominal']['workspace_level']:.4g}", "—"]]
    rows += [[name, v["label"], f"{v['eta']:.4g}", f"{v['workspace_level']:.4g}",
              f"{100 * v['output_error_tracked_rel']:.3g} %"] for name, v in box["vertices"].items()]
    rows.append(["box (certificate)", box["box"], f"{payload['eta']:.4g}", f"{payload['workspace_level']:.4g}", "—"])
    reporter.table("modelling error over the material box (η: the largest, c: the smallest)",
                   ["model", "material", "η", "c", "output error (tracked)"], rows)


def _write_bound_yaml(path: Path, payload: dict[str, Any]) -> Path:
    """``bound.yaml``: the η and c the certificate rests on, and what they rest on."""
    import yaml

    from ..artifacts import write_text_atomic

    record = {"eta": payload["eta"], "workspace_level": payload["workspace_level"],
              "eta_rests_on": payload["eta_rests_on"], "plant": payload["plant"]}
    if "material_box" in payload:
        record["material_box"] = payload["material_box"]
    write_text_atomic(path, yaml.safe_dump(record, sort_keys=False, allow_unicode=True))
    return path


register(
    Stage(
        name="bound",
        help=STAGE_HELP["bound"],
        sections=lambda config: ("plant", "bound", "material.uncertainty"),
        upstream=_upstream,
        input_files=lambda config, base: [],
        compute=compute,
    )
)
