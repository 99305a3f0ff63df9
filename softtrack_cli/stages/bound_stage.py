"""Stage ``bound``: the modelling-error bound η over the workspace (method.md §4, (57)–(58))."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..config import PipelineConfig
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register
from .parameters import parameter_keys, same_names


#: The config key of each parameter of the sampling, the plant, η and the workspace that is
#: not the ``bound`` key of the same name (:func:`compute` adds those).
BOUND_KEYS: dict[str, str] = {
    "h": "assemble -> h",
    "tension_min": "assemble -> actuation -> tension_min",
    "tension_max": "assemble -> actuation -> tension_max",
    "pretension": "assemble -> actuation -> pretension",
    "substeps": "plant -> substeps",
    "rho_inf": "plant -> rho_inf",
}


def _upstream(config: PipelineConfig) -> tuple[str, ...]:
    base = ("assemble", "reduce")
    return base + (("mesh",) if config.assemble.source == "mesh" else ())


def compute(ctx: StageContext) -> StageOutput:
    from ..bound.residual import modelling_error_bound, simulate_projected
    from ..bound.sampling import TensionBox, workspace_inputs
    from ..bound.workspace import tip_workspace
    from ..codecs.impulse import IMPULSE_GROUP, impulse_to_payload
    from ..codecs.model import sampled_from_artifact
    from ..codecs.reduced import reduced_from_payload

    section, plant_cfg = ctx.config.bound, ctx.config.plant
    sampled = sampled_from_artifact(ctx.inputs["assemble"])
    mech, h = sampled.mech, sampled.h
    reduced = reduced_from_payload(ctx.inputs["reduce"])
    if section.body_length is not None:
        body_length = section.body_length
    elif "mesh" in ctx.inputs:
        nodes = ctx.inputs["mesh"].read("nodes")
        body_length = float(np.max(nodes.max(axis=0) - nodes.min(axis=0)))
    else:
        raise config_error("bound -> body_length", "required when the model comes from files (no mesh)")
    if section.f_max is not None and section.f_max > 0.5 / h:
        raise config_error("bound -> f_max", f"above the Nyquist frequency {0.5 / h:g} Hz of assemble.h")
    keys = {**same_names("bound", type(section).model_fields), **BOUND_KEYS}
    with ctx.reporter.progress("bound") as progress:
        with parameter_keys(keys):
            box = TensionBox(mech.tension_min, mech.tension_max, mech.pretension)
            excitation = workspace_inputs(
                box, h, section.duration, corners=section.corners, max_corners=section.max_corners,
                n_random=section.n_random, hold_time=section.hold_time, n_chirp=section.n_chirp,
                f_min=section.f_min, f_max=section.f_max, seed=section.seed,
            )
            if section.plant != "nonlinear":
                simulator = _simulator(ctx.config, sampled)
        progress("simulating", 0.1)
        nonlinear_stats = None
        if section.plant == "nonlinear":
            with parameter_keys(keys):
                projected, nonlinear_stats = _nonlinear_projected(
                    ctx, mech, h, reduced, excitation, lambda msg, f: progress(msg, 0.1 + 0.75 * f))
        else:
            try:
                with parameter_keys(keys):
                    projected = simulate_projected(
                        simulator, excitation.inputs, reduced, mech.C_m, mech.C_t, method=section.method,
                        progress=lambda msg, f: progress(msg, 0.1 + 0.75 * f),
                    )
            finally:
                if hasattr(simulator, "close"):
                    simulator.close()  # the accurate plant's worker threads, if it started any
        progress("η and c", 0.9)
        with parameter_keys(keys):
            bound = modelling_error_bound(projected, reduced, level_margin=section.level_margin)
            vertices = _box_bounds(ctx, mech, reduced, excitation.inputs,
                                   lambda msg, f: progress(msg, 0.9 + 0.09 * f))
        try:
            with parameter_keys(keys):
                ws = tip_workspace(mech.K, mech.H, mech.C_m, mech.measured_names, excitation.inputs, body_length,
                                   marker=section.marker, trajectory_outputs=projected.measured, box=box)
            reach = _eps_reach(projected, reduced, mech.measured_names, section.marker)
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
        "plant": section.plant, "rho_inf": float(plant_cfg.rho_inf),
        "substeps": int(plant_cfg.substeps if nonlinear_stats is None else nonlinear_stats["plant_substeps"]),
        "eps_reach": dict(reach.as_dict(), marker=section.marker),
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
    timings: dict[str, float] = {}
    if nonlinear_stats is not None:
        cpu = nonlinear_stats.pop("batch_cpu_s")  # timings are not results (same inputs, same bytes)
        timings.update({f"nonlinear_batch_{i:03d}_cpu_s": t for i, t in enumerate(cpu)}, nonlinear_cpu_s=sum(cpu))
        payload["nonlinear"] = dict(nonlinear_stats)
    if projected.impulse is not None:
        # the cable columns' impulse response on the accurate plant: stage simulate continues it
        payload[IMPULSE_GROUP] = impulse_to_payload(projected.impulse)

    def plots() -> Path:
        from ..plots import plot_eps_series, plot_workspace

        plot_workspace(ctx.out_dir / "bound_workspace.png", ws)
        return plot_eps_series(ctx.out_dir / "bound_eps.png", bound.series_time, bound.eps_norm_series, bound.eta)

    def reach_plot() -> Path:
        from ..plots import plot_eps_reach

        label = f"{section.plant} plant"
        return plot_eps_reach(ctx.out_dir / "bound_eps_reach.png", {label: reach}, {label: bound.eta})

    def write_yaml() -> Path:
        return _write_bound_yaml(ctx, payload)

    def summary(reporter) -> None:
        reporter.info(
            f"bound: {bound.n_trajectories} trajectories × {bound.n_steps} steps on the "
            f"{_plant_words(section.plant, payload['substeps'], plant_cfg.rho_inf)}"
        )
        if nonlinear_stats is not None:
            st = nonlinear_stats
            reporter.info(
                f"bound: nonlinear plant on {st['workers']} worker(s), {st['batches']} batches: "
                f"{st['iterations'] / max(st['substeps'], 1):.2f} solves per substep, {st['refactorisations']} "
                f"refactorisations, {st['subdivisions']} subdivided substeps, {st['line_searches']} line searches")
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
        _report_reach(reporter, reach, section.marker)
        if vertices:
            _box_summary(reporter, payload)

    return StageOutput(payload=payload, summary=summary, side_files=[write_yaml, plots, reach_plot], timings=timings)


def _plant_words(plant: str, substeps: int, rho_inf: float) -> str:
    if plant == "accurate":
        return f"accurate plant (generalised-α, {substeps} substeps, ρ∞ = {rho_inf:g})"
    if plant == "nonlinear":
        return f"nonlinear robot (corotational, generalised-α, {substeps} substeps, ρ∞ = {rho_inf:g})"
    return "backward-Euler design model"


def _nonlinear_projected(ctx: StageContext, mech, h: float, reduced, excitation, progress):
    """Bound's trajectories on the corotational plant (``bound.plant: nonlinear``, method.md §4, §10).

    Returns the projected trajectories and the solver's work (with ``plant_substeps``).
    Refuses a model without a mesh (exit 2); a Newton failure or a missing equilibrium is a
    NumericalError located at ``bound -> plant`` (exit 3).
    """
    from ..bound.nonlinear import NonlinearBoundFailure, NonlinearPlantSpec, simulate_projected_nonlinear
    from ..codecs.mesh import body_from_payload
    from ..errors import NumericalError
    from ..fem.corotational import solve_equilibrium
    from ..simulate.nonlinear_plant import DEFAULT_NONLINEAR_SUBSTEPS
    from .nonlinear_setup import covered, nonlinear_body

    section = ctx.config.bound
    covered(ctx.config, "bound -> plant")
    body = nonlinear_body(ctx.config, body_from_payload(ctx.inputs["mesh"]), mech)
    substeps = section.nonlinear_substeps or DEFAULT_NONLINEAR_SUBSTEPS
    try:
        equilibrium = solve_equilibrium(body, mech.pretension, start=mech.equilibrium)
    except NumericalError as exc:
        raise NumericalError(f"[bound -> plant] the nonlinear plant has no equilibrium under the pretension "
                             f"and gravity: {exc}") from None
    spec = NonlinearPlantSpec(body, mech, h, int(substeps), float(ctx.config.plant.rho_inf), equilibrium)
    try:
        projected, stats = simulate_projected_nonlinear(spec, excitation.inputs, reduced, workers=section.workers,
                                                        progress=progress)
    except NonlinearBoundFailure as exc:
        j = exc.trajectory
        raise NumericalError(f"[bound -> plant] the nonlinear plant failed on trajectory {j} of the sweep (a "
                             f"{excitation.kinds[j]} excitation): {str(exc).split(': ', 1)[1]}; nothing was written") from None
    except NumericalError as exc:
        raise NumericalError(f"[bound -> plant] the nonlinear plant: {exc}; nothing was written") from None
    return projected, dict(stats, plant_substeps=int(substeps))


def _eps_reach(projected, reduced, names, marker: str):
    """‖ε_k‖ against the tip's distance from rest (:mod:`softtrack_cli.bound.reach`)."""
    from ..bound.reach import eps_against_reach, eps_norms, tip_distance

    return eps_against_reach(eps_norms(projected, reduced), tip_distance(projected.measured, names, marker))


def _report_reach(reporter, reach, marker: str) -> None:
    rows = [[f"{1e3 * lo:.3g}–{1e3 * hi:.3g}", int(n), "—" if n == 0 else f"{mx:.4g}", "—" if n == 0 else f"{p:.4g}"]
            for lo, hi, n, mx, p in zip(reach.edges[:-1], reach.edges[1:], reach.count, reach.eps_max, reach.eps_p95)]
    reporter.table(f"‖ε_k‖ against the {marker}'s distance from rest", ["distance (mm)", "steps", "max ‖ε‖",
                                                                      "95th percentile"], rows)


def _write_bound_yaml(ctx: StageContext, payload: dict) -> Path:
    """``bound.yaml``: the η and c the certificate rests on and what they rest on (the nominal model
    or the material box), the plant, the ε-against-reach table and the solver's work."""
    import yaml

    from .. import __version__
    from ..artifacts import write_text_atomic
    from ..codecs.plain import plain

    keys = ("plant", "substeps", "rho_inf", "eta", "workspace_level", "eta_rests_on", "level_margin",
            "max_state_norm", "max_reduced_state_norm", "n_trajectories", "n_steps", "output_error", "eps_reach",
            "nonlinear", "material_box")
    record = {k: payload[k] for k in keys if k in payload}
    record["provenance"] = {name: art.content_hash for name, art in sorted(ctx.inputs.items())}
    record["tool_version"] = __version__
    path = ctx.out_dir / "bound.yaml"
    write_text_atomic(path, yaml.safe_dump(plain(record), sort_keys=False, allow_unicode=True))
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


def _simulator(config: PipelineConfig, sampled):
    """The linear plant ``bound.plant`` names (``accurate`` or ``design``) for the model ``sampled``.

    Raises
    ------
    ParameterError
        A bad plant parameter (``substeps``, ``rho_inf``).
    """
    from ..model.plant import AccuratePlant

    if config.bound.plant == "accurate":
        return AccuratePlant.from_mechanical(sampled.mech, sampled.h, substeps=config.plant.substeps,
                                             rho_inf=config.plant.rho_inf)
    return sampled.design_system()


def _box_bounds(ctx: StageContext, mech, reduced, inputs: np.ndarray, progress) -> list[dict]:
    """η and c at every vertex of ``material.uncertainty`` (none without it): the vertex's model
    on the plant ``bound.plant``, the same excitations, the nominal reduced model."""
    from ..bound.residual import modelling_error_bound, simulate_projected
    from .material_box import material_box, vertex_models

    section = ctx.config.bound
    if material_box(ctx.config) is None:
        return []
    if section.plant == "nonlinear":
        raise config_error("material -> uncertainty", "the material box is measured on the linear plants "
                           "(bound.plant accurate or design), not on the nonlinear one")
    out = []
    models = vertex_models(ctx.config, ctx.base_dir, ctx.out_dir, ctx.reporter, mech)
    for j, vm in enumerate(models):
        progress(f"material box: vertex {vm['vertex'].name}", j / len(models))
        simulator = _simulator(ctx.config, vm["sampled"])
        vmech = vm["sampled"].mech
        try:
            projected = simulate_projected(simulator, inputs, reduced, vmech.C_m, vmech.C_t, method=section.method)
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
