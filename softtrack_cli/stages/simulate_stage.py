"""Stage ``simulate``: the designed loop on the full-order robot (method.md §8, Section VI-G).

Every scenario of the config runs on the accurate full-order plant (or the backward-Euler
design model, as an option), never on the reduced model; with ``simulate.nonlinear`` also on
the nonlinear robot, the corotational full-order plant (method.md §10), built once from the
mesh. Writes ``simulation.h5`` (every signal of every scenario, on each plant),
``metrics.yaml`` and one figure per scenario.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ..config import PipelineConfig
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register
from .parameters import parameter_keys


#: A scenario that saturates a cable more than this fraction of the time is warned about
#: (most of the time: the targets or speed ask more than the cables give).
SATURATION_WARNING = 0.5

#: A scenario whose tip, on the nonlinear robot, is farther from the wanted trajectory than
#: this many times its RMS error on the linear plant is warned about: the loop's behaviour
#: does not carry over to the robot at that motion (small motions agree to ~1e-5, and the
#: nonlinearity's share grows with the reach: a factor of ten is no longer the same loop).
NONLINEAR_DEPARTURE_WARNING = 10.0


def _trajectory_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    from .scenario_setup import trajectory_files

    return trajectory_files(config, base_dir)


def _upstream(config: PipelineConfig) -> tuple[str, ...]:
    base = ("assemble", "reduce", "synth-observer", "synth-controller")
    mesh = ("mesh",) if config.simulate.nonlinear else ()  # the corotational plant's elements
    return base + (("bound",) if _continues_bound(config) else ()) + mesh


def _continues_bound(config: PipelineConfig) -> bool:
    """True when the impulse responses continue the ones stage ``bound`` computed: both run
    the accurate plant (the same ``plant`` section), simulate by convolution (``fast``)."""
    sim = config.simulate
    return sim.fast and sim.plant == "accurate" and config.bound.plant == "accurate"


def compute(ctx: StageContext) -> StageOutput:
    from ..codecs.design import loop_from_artifacts
    from ..codecs.impulse import impulse_from_artifact
    from ..codecs.model import sampled_from_artifact
    from ..errors import InputError
    from ..model.loads import force_directions, point_load
    from ..simulate.closed_loop import ActuatorLimits
    from ..simulate.loop_plants import FullOrderPlant, ImpulseResponsePlant
    from ..simulate.metrics import scenario_metrics
    from ..simulate.scenarios import impulse_horizons, run_baseline, run_scenario, static_gain
    from .scenario_setup import shaped_scenarios

    cfg, plant_cfg = ctx.config.simulate, ctx.config.plant
    if cfg.nonlinear:
        from .nonlinear_setup import covered

        covered(ctx.config, "simulate -> nonlinear")  # before any work
    sampled = sampled_from_artifact(ctx.inputs["assemble"])
    mech, h = sampled.mech, sampled.h
    design = loop_from_artifacts(ctx.inputs["reduce"], ctx.inputs["synth-observer"], ctx.inputs["synth-controller"])
    if cfg.feedforward and design.feedforward is None:
        raise config_error("simulate -> feedforward", "the controller was designed without feedforward (controller.feedforward: false)")
    if cfg.feedforward is False and design.follows_model:
        raise config_error("simulate -> feedforward", "the model-following law needs its feedforward s* "
                           "(it is what makes the tip follow the trajectory); leave feedforward unset")
    feedforward = design.feedforward is not None if cfg.feedforward is None else bool(cfg.feedforward)
    names = list(mech.tracked_names)
    try:
        load = point_load(mech, marker=cfg.marker)
    except (InputError, KeyError, ValueError) as exc:
        raise config_error("simulate -> marker", str(exc)) from None
    limits = ActuatorLimits.from_mechanical(mech)
    timings: dict[str, float] = {}
    keys = {"feedforward": "simulate -> feedforward", "substeps": "plant -> substeps", "rho_inf": "plant -> rho_inf"}
    with ctx.reporter.progress("simulate") as progress, parameter_keys(keys):
        progress("building the plant", 0.02)
        G = static_gain(mech)
        shaped = shaped_scenarios(ctx.config, ctx.base_dir, mech, design, limits, G)
        scenarios = [item.scenario for item in shaped]
        if not scenarios:
            raise config_error("simulate", "no scenario: give at least one of point_to_point, push, sinusoid, "
                               "beyond_workspace, trajectories")
        # load columns only along the directions the scenarios push (one push: one column)
        basis = force_directions([sc.push.force for sc in scenarios if sc.push is not None])
        if cfg.plant == "accurate":
            full = FullOrderPlant.accurate(mech, h, substeps=plant_cfg.substeps, rho_inf=plant_cfg.rho_inf, load=load,
                                           force_basis=basis, W=design.reduced.W)
        else:
            full = FullOrderPlant.backward_euler(mech, h, scheme=sampled.scheme, load=load, force_basis=basis,
                                                 W=design.reduced.W)
        plant = full
        continued = 0
        if cfg.fast:
            progress("impulse responses of the full plant", 0.05)
            start = impulse_from_artifact(ctx.inputs["bound"]) if "bound" in ctx.inputs else None
            continued = 0 if start is None else start.periods
            try:
                # sampled as far as the scenarios use them, and no further
                horizon, load_horizon = impulse_horizons(scenarios)
                plant = ImpulseResponsePlant.from_plant(full, tol=cfg.impulse_tol, start=start,
                                                        horizon=horizon, load_horizon=load_horizon,
                                                        progress=lambda msg, f: progress(msg, 0.05 + 0.25 * f))
            finally:
                full.close()
        nonlinear = None
        if cfg.nonlinear:
            from ..codecs.mesh import body_from_payload
            from .nonlinear_setup import nonlinear_plant

            progress("the nonlinear plant: its equilibrium", 0.3)
            t0 = time.perf_counter()
            nonlinear = nonlinear_plant(ctx.config, body_from_payload(ctx.inputs["mesh"]), mech, h,
                                        where="simulate -> nonlinear", load=load, force_basis=basis,
                                        W=design.reduced.W)
            timings["nonlinear_build_s"] = time.perf_counter() - t0
        loop_options = dict(feedforward=feedforward, anti_windup=cfg.anti_windup,
                            back_calculation_gain=cfg.back_calculation_gain,
                            noise_std=cfg.noise_std if cfg.noise_std > 0 else None, seed=cfg.seed)
        results: dict[str, Any] = {}
        metrics: dict[str, Any] = {}
        series: dict[str, Any] = {}
        for i, item in enumerate(shaped):
            sc = item.scenario
            at = 0.3 + 0.6 * i / len(scenarios)
            progress(sc.name, at)
            res = run_scenario(sc, design, plant, limits, s_star=item.s_star, **loop_options)
            m = scenario_metrics(res, sc.wanted, names, push=sc.push, manifold_radius_sq=cfg.manifold_radius_sq,
                                 judged_from=sc.start)
            entry = {"closed_loop": m.to_dict(), "amplitude": sc.amplitude, "kind": sc.kind,
                     "allow_saturation": bool(sc.allow_saturation),
                     "shaping": None if item.shaped is None else {
                         "method": item.shaped.method, "exact": bool(item.shaped.exact),
                         "preview_samples": int(item.shaped.preview), "residual": float(item.shaped.residual),
                         "s_max": float(item.shaped.s_max),
                         "s_bound": None if item.shaped.bound is None else float(item.shaped.bound)},
                     "warning": item.warning, "info": sc.info}
            series[sc.name] = {"closed_loop": _signals(res, sc.wanted)}
            res_nl = None
            if nonlinear is not None:
                res_nl = _run_nonlinear(sc, item.s_star, design, nonlinear, limits, loop_options, timings,
                                        lambda msg, f, at=at: progress(f"{sc.name} on the nonlinear plant",
                                                                       at + 0.6 * f / len(scenarios)))
                m_nl = scenario_metrics(res_nl, sc.wanted, names, push=sc.push,
                                        manifold_radius_sq=cfg.manifold_radius_sq, judged_from=sc.start)
                entry["nonlinear"] = m_nl.to_dict()
                entry["nonlinear_solver"] = nonlinear.stepper.stats.as_dict()
                entry["nonlinear_vs_linear"] = _tip_difference(res, res_nl, names, cfg.marker)
                series[sc.name]["nonlinear"] = _signals(res_nl, sc.wanted)
            if cfg.open_loop_baseline:
                base = run_baseline(sc, plant, limits, G)
                mb = scenario_metrics(base, sc.wanted, names, push=sc.push, judged_from=sc.start)
                entry["open_loop"] = mb.to_dict()
                series[sc.name]["open_loop"] = _signals(base, sc.wanted)
                results[sc.name] = (res, base, sc, res_nl)
            else:
                results[sc.name] = (res, None, sc, res_nl)
            metrics[sc.name] = entry
        if plant is full:
            full.close()

    def side_files() -> Path:
        import yaml

        from ..artifacts import write_text_atomic
        from ..codecs.plain import plain
        from ..plots import plot_scenario

        for name, (res, base, sc, res_nl) in results.items():
            axes = sc.info.get("axes") or []
            plane = axes if len(axes) == 2 else None
            plot_scenario(ctx.out_dir / f"simulate_{name}.png", res, base, sc.wanted, names, mech.cable_names, limits,
                          plane=plane, nonlinear=res_nl)
        path = ctx.out_dir / "metrics.yaml"
        write_text_atomic(path, yaml.safe_dump(plain(metrics), sort_keys=False))
        return path

    def summary(reporter) -> None:
        reporter.info(
            f"simulate: {len(scenarios)} scenario(s) on the {'accurate plant' if cfg.plant == 'accurate' else 'backward-Euler plant'} "
            f"(full order, {2 * mech.n} states), tension limits on, {design.reference_kind} reference, "
            f"feedforward {'on' if feedforward else 'off'}, anti-windup {cfg.anti_windup}"
        )
        if nonlinear is not None:
            reporter.info(
                f"simulate: and on the nonlinear robot: the corotational plant ({ctx.config.assemble.element} elements, "
                f"{2 * mech.n} states, generalised-α ρ∞ = {plant_cfg.rho_inf:g}, {nonlinear.stepper.substeps} substeps, "
                f"modified Newton), from its equilibrium under the pretension"
                + (" and gravity" if ctx.config.assemble.gravity is not None else "")
                + "; the certificate covers the linear plant only"
            )
        for item in shaped:
            if item.warning:
                reporter.warn(f"simulate: {item.warning} (allowed: it runs saturated, and the certificate does not cover it)")
        if cfg.fast:
            cut = (f"output error ≤ {plant.tail:.1e} per unit input" if plant.tail > 0
                   else "the scenarios' length: no truncation error")
            reporter.info(
                f"simulate: by convolution with {plant.periods} periods of impulse response ({cut}"
                + (f"; the push column {plant.load_horizon} periods" if plant.n_force else "") + ")"
                + (f"; the cables' first {continued} periods are bound's" if continued else "")
            )
        rows = []
        for name, entry in metrics.items():
            cl = entry["closed_loop"]
            ol_axes = entry.get("open_loop", {}).get("axes", {})
            nl_axes = entry.get("nonlinear", {}).get("axes", {})
            for axis, ax in cl["axes"].items():
                if not str(axis).startswith(cfg.marker + "."):
                    continue
                row = [name, axis, _mm(ax["rms_error"]), _mm(ax["steady_state_error"]),
                       _s(ax["settling_time"]), _pct(ax["overshoot"])]
                if nonlinear is not None:
                    nl = nl_axes.get(axis, {})
                    row += [_mm(nl.get("rms_error")), _mm(nl.get("steady_state_error")), _s(nl.get("settling_time"))]
                rows.append(row + [_mm(ol_axes.get(axis, {}).get("rms_error"))])
        columns = ["scenario", "axis", "RMS (mm)", "steady (mm)", "settling (s)", "overshoot"]
        if nonlinear is not None:
            columns += ["nonlinear RMS (mm)", "nonlinear steady (mm)", "nonlinear settling (s)"]
        title = "closed loop on the full-order plant" + (" (linear, then nonlinear)" if nonlinear is not None else "")
        reporter.table(title, columns + ["open-loop RMS (mm)"], rows)
        track = []
        for name, entry in metrics.items():
            cl = entry["closed_loop"]
            amp = entry.get("amplitude")
            if cl.get("tip_rms_error") is None:
                continue
            pct = (lambda v: "—" if v is None or not amp else f"{100 * v / amp:.3g} %")
            row = [name, _mm(amp), _mm(cl["tip_rms_error"]), pct(cl["tip_rms_error"])]
            if nonlinear is not None:
                nl = entry["nonlinear"]
                row += [_mm(nl["tip_rms_error"]), pct(nl["tip_rms_error"])]
            track.append(row + [_mm(cl.get("reference_rms_error")), _mm(cl.get("tip_rms_error_reference"))])
        columns = ["scenario", "size (mm)", "tip − wanted (mm)", "of the size"]
        if nonlinear is not None:
            columns += ["nonlinear tip − wanted (mm)", "nonlinear, of the size"]
        reporter.table("the tip on the wanted trajectory (RMS from the trajectory's start)",
                       columns + ["reference − wanted (mm)", "tip − reference (mm)"], track)
        for name, entry in metrics.items():
            for plant_name, key in (("", "closed_loop"), ("nonlinear robot: ", "nonlinear")):
                push = entry.get(key, {}).get("push")
                if push:
                    reporter.info(
                        f"simulate: {name}: {plant_name}push peak {1e3 * push['peak_deviation']:.2f} mm, "
                        f"recovered {'in %.2f s' % push['recovery_time'] if push['recovered'] else 'NOT'} "
                        f"(to {1e3 * push['recovery_tolerance']:.3f} mm)"
                    )
            if "nonlinear" in entry:
                nl, cl, cmp, newton = entry["nonlinear"], entry["closed_loop"], entry["nonlinear_vs_linear"], \
                    entry["nonlinear_solver"]
                reporter.info(
                    f"simulate: {name}: nonlinear robot: tip reach {_mm(nl['tip_reach'])} mm (linear "
                    f"{_mm(cl['tip_reach'])} mm), largest |tip − linear tip| {_mm(cmp['max_tip_difference'])} mm"
                    + (f" ({100 * cmp['relative']:.3g} % of the linear reach)" if cmp["relative"] is not None else "")
                    + f", peak tension {max(nl['peak_tension']):.3f} N (linear {max(cl['peak_tension']):.3f} N); "
                    f"Newton {newton['iterations'] / max(newton['substeps'], 1):.2f} solves per substep, "
                    f"{newton['refactorisations']} refactorisations"
                    + (f", {newton['subdivisions']} subdivided substeps" if newton["subdivisions"] else "")
                    + (f", up to {newton['max_inverted']} inverted elements" if newton["max_inverted"] else "")
                )
            cl = entry["closed_loop"]
            sat = float(np.max(cl["saturation_fraction"]))
            reporter.info(f"simulate: {name}: max |u| {float(cl['max_abs_u']):.3f} N, saturated "
                          f"{100 * sat:.1f} % of the time (worst cable)")
            nl = entry.get("nonlinear")
            if (nl is not None and not entry.get("allow_saturation") and (cl.get("tip_rms_error") or 0.0) > 0.0
                    and nl["tip_rms_error"] > NONLINEAR_DEPARTURE_WARNING * cl["tip_rms_error"]):
                reporter.warn(f"simulate: {name}: on the nonlinear robot the tip is {_mm(nl['tip_rms_error'])} mm RMS "
                              f"from the wanted trajectory, {nl['tip_rms_error'] / cl['tip_rms_error']:.3g} times the "
                              "linear plant's: the certified loop's behaviour does not carry over to this motion "
                              "(the certificate covers the linear model)")
            if sat > SATURATION_WARNING and not entry.get("allow_saturation"):
                reporter.warn(f"simulate: {name} saturates {100 * sat:.0f} % of the time: its targets or "
                              "speed ask more than the cables give on this plant; move them inside the "
                              "workspace or slow the trajectory")

    payload = {"scenarios": series, "h": float(h), "plant": cfg.plant, "tracked_names": names}
    if cfg.fast:
        payload["impulse"] = {"periods": int(plant.periods), "tail": float(plant.tail),
                              "load_periods": int(plant.load_horizon), "periods_from_bound": int(continued)}
    if nonlinear is not None:
        st = nonlinear.stepper
        payload["nonlinear"] = {
            "plant": nonlinear.kind, "element": ctx.config.assemble.element, "substeps": int(st.substeps),
            "rho_inf": float(plant_cfg.rho_inf), "dofs": int(st.n),
            "equilibrium_max_displacement": float(np.abs(st.u0).max()),
            "equilibrium_iterations": int(st.equilibrium.iterations),
        }
    return StageOutput(payload=payload, summary=summary, side_files=[side_files], timings=timings)


def _run_nonlinear(sc, s_star, design, plant, limits, loop_options: dict, timings: dict, progress):
    """The scenario's loop on the nonlinear plant (the same reference input, options and noise
    as on the linear plant), its Newton statistics counted afresh; a Newton failure is an error
    located at the scenario (exit 3, and no artifact is written)."""
    from ..errors import NumericalError
    from ..simulate.nonlinear_plant import NewtonFailure, StepperStats
    from ..simulate.scenarios import run_scenario

    plant.stepper.stats = StepperStats()
    t0 = time.perf_counter()
    try:
        res = run_scenario(sc, design, plant, limits, s_star=s_star, progress=progress, **loop_options)
    except NewtonFailure as exc:
        raise NumericalError(
            f"[simulate -> nonlinear] scenario {sc.name!r} on the nonlinear plant (corotational): {exc}. "
            "Nothing was written; the scenario asks more than the mesh's elements follow at this "
            "time step: a smaller target, a slower move or more simulate.nonlinear_substeps") from None
    timings[f"nonlinear_{sc.name}_s"] = time.perf_counter() - t0
    return res


def _tip_difference(linear, nonlinear, names, marker: str) -> dict[str, float | None]:
    """``max_k ‖y_tip,k(nonlinear) − y_tip,k(linear)‖``, m, and as a fraction of the linear
    tip's largest distance from the equilibrium (None without tip rows or motion)."""
    rows = [i for i, n in enumerate(names) if str(n).startswith(f"{marker}.")]
    if not rows:
        return {"max_tip_difference": None, "relative": None}
    diff = float(np.max(np.linalg.norm(nonlinear.y_t[:, rows] - linear.y_t[:, rows], axis=1)))
    scale = float(np.max(np.linalg.norm(linear.y_t[:, rows], axis=1)))
    return {"max_tip_difference": diff, "relative": diff / scale if scale > 0 else None}


def _signals(res, wanted) -> dict[str, np.ndarray]:
    return {
        "t": res.t, "wanted": wanted, "y_t": res.y_t, "y_ref": res.y_ref, "y_m": res.y_m, "u": res.u,
        "u_command": res.u_command, "tension": res.tension, "saturation": res.saturation.astype(np.int8),
        "x_r": res.x_r, "x_hat": res.x_hat, "x_i": res.x_i, "force": res.force,
    }


def _mm(v) -> str:
    return "—" if v is None else f"{1e3 * float(v):.3g}"


def _s(v) -> str:
    return "—" if v is None else f"{float(v):.2f}"


def _pct(v) -> str:
    return "—" if v is None else f"{100 * float(v):.1f} %"


register(
    Stage(
        name="simulate",
        help=STAGE_HELP["simulate"],
        sections=lambda config: ("plant", "simulate"),
        upstream=_upstream,
        input_files=lambda config, base: _trajectory_files(config, base),
        compute=compute,
    )
)
