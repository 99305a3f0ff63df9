"""Stage ``tune``: the automatic design search (softtrack_cli/tune/), its artifact and report.

It reads ``assemble``, ``reduce`` and ``bound``, shapes the config's scenarios once, builds the
robot's exact sampled plant and the other models' (``certify.other_models``, else this config's
mesh refined by ``tune.refined_model``; and the vertices of ``material.uncertainty``), searches the design's free choices on a runner
(``--workers``, ``--scheduler``), confirms the chosen design on the backward-Euler design model
(the check ``certify`` makes by ARPACK) and writes ``tune.h5``, ``tune.yaml`` (the chosen keys,
to paste into a config), ``tune_front.png`` and the front's table.

When the config leaves the design free (:func:`~.design_choice.uses_tune`), ``synth-observer`` and
``synth-controller`` read the chosen keys from ``tune.h5`` (:func:`~.design_choice.effective_section`) and list
``tune`` upstream, so the ordinary stages make exactly the chosen design.

Nothing certified: the artifact records the reasons (softtrack_cli/tune/explain.py) and the
stage fails with exit 3.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import PipelineConfig
from ..errors import DesignImpossibleError, InputError
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register
from .parameters import parameter_keys

#: Rows of the Pareto front printed by the stage (tune.yaml and tune.h5 keep them all).
FRONT_ROWS_SHOWN = 12


def _trajectory_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    from .scenario_setup import trajectory_files

    return trajectory_files(config, base_dir)


def _space(config: PipelineConfig):
    from ..tune.space import ControllerChoice, ObserverChoice, SearchSpace

    t, o, c = config.tune, config.observer, config.controller
    decoupled = c.reference == "decoupled"
    return SearchSpace(
        observer_decay_rates=tuple(t.observer_decay_rates), controller_decay_rates=tuple(t.controller_decay_rates),
        disturbance_orders=tuple(t.disturbance_orders), observer_gain_bounds=tuple(t.observer_gain_bounds),
        controller_gain_bounds=tuple(t.controller_gain_bounds), effort_penalties=tuple(t.effort_penalties),
        condition_bounds=tuple(t.condition_bounds),
        reference_pole_factors=tuple(t.reference_pole_factors) if decoupled else None,
        base_observer=ObserverChoice(0.0, int(o.disturbance_order), float(o.gain_bound)),
        base_controller=ControllerChoice(0.0, float(c.gain_bound), float(c.effort_penalty), float(c.condition_bound),
                                         float(c.reference_pole_factor) if decoupled else None),
        rounds=int(t.rounds), fastest_on=t.fastest_on, incumbents=int(t.incumbents),
        tracking_limit=t.tracking_limit, radius_limit=t.radius_limit,
    )


def _reference_design(reduced, ccfg):
    """A loop with the reference model only (zero gains): what the scenarios are shaped with.

    The model-following reference is the design model, built and output-scaled exactly as
    :func:`~softtrack_cli.lmi.scaling.design_controller_physical` builds it; the other laws'
    references depend on the candidate and are rebuilt per candidate (the placeholder here only
    builds the wanted trajectories).
    """
    from ..lmi.loop import LoopDesign
    from ..lmi.reference import reference_model
    from ..lmi.scaling import output_scaling, scaled_model

    r, m, p_t = reduced.r, reduced.m, reduced.C_t.shape[0]
    kind = "model-following" if ccfg.reference == "model-following" else "plant"
    scaling = output_scaling(reduced)
    ref_s = reference_model(scaled_model(reduced, scaling), kind)
    ref = replace(ref_s, C_s=ref_s.C_s * scaling.tracked[:, None])
    p_m = reduced.C_m.shape[0]
    return LoopDesign(reduced=reduced, A_o=np.zeros((r + m, r + m)), B_o=np.zeros((r + m, m)),
                      C_o=np.zeros((p_m, r + m)), K_o=np.zeros((r + m, p_m)), q_d=0,
                      A_s=ref.A_s, B_s=ref.B_s, C_s=ref.C_s, L=np.zeros((m, r)), L_star=np.zeros((m, r)),
                      L_i=np.zeros((m, p_t)), feedforward=np.eye(m) if kind == "model-following" else None,
                      alpha_o=0.0, alpha_c=0.0, reference_kind=kind)


def refined_spec(config: PipelineConfig):
    """The default other model (``tune.refined_model``), or None: this config's mesh refined."""
    from ..config import OtherModel

    f = config.tune.refined_model
    mesh = config.mesh
    if f is None or config.certify.other_models or config.assemble.source == "files":
        return None
    if mesh.source == "trunk":
        over = {"mesh": {"trunk": {"refinement": float(mesh.trunk.refinement) * f}}}
    elif mesh.source == "box":
        over = {"mesh": {"box": {"divisions": [max(1, int(round(d * f))) for d in mesh.box.divisions]}}}
    elif mesh.source == "surface" and mesh.surface is not None:
        over = {"mesh": {"surface": {"element_size": float(mesh.surface.element_size) / f}}}
    else:
        return None
    return OtherModel(name="refined", overrides=over)


def _other_plants(ctx: StageContext, mech, h: float, basis, marker: str) -> list[tuple[str, Any]]:
    """The other models' exact sampled plants (names and sampling checked against the robot)."""
    from ..model.modal_plant import ModalPlant
    from ..model.loads import point_load
    from ..simulate.robustness import match_names
    from .other_models import other_models

    config = ctx.config
    extra = refined_spec(config)
    key = "certify -> other_models"
    if extra is not None:
        config = config.model_copy(update={"certify": config.certify.model_copy(update={"other_models": [extra]})})
        key = "tune -> refined_model"
    names = {"cables": tuple(mech.cable_names), "measured": tuple(mech.measured_names),
             "tracked": tuple(mech.tracked_names)}
    out = []
    for j, om in enumerate(other_models(config, ctx.base_dir, ctx.out_dir, ctx.reporter)):
        other, other_h = om["sampled"].mech, om["sampled"].h
        try:
            match_names(names, {"cables": tuple(other.cable_names), "measured": tuple(other.measured_names),
                                "tracked": tuple(other.tracked_names)}, om["name"])
            if abs(other_h - h) > 1e-12 * h:
                raise InputError(f"model {om['name']!r} was assembled at h = {other_h} s, the design at {h} s")
            load = point_load(other, marker) if basis.shape[1] else None
            plant = ModalPlant.from_mechanical(other, h, load=load, force_basis=basis if load is not None else None)
        except InputError as exc:
            raise config_error(f"{key} -> [{j}]" if extra is None else key, str(exc)) from None
        out.append((om["name"], plant))
    return out + _box_plants(ctx, mech, h, basis, marker)


def _box_plants(ctx: StageContext, mech, h: float, basis, marker: str) -> list[tuple[str, Any]]:
    """The exact sampled plants of the ``material.uncertainty`` vertices (none without a box):
    every candidate must also be stable there, as on the other models."""
    from ..model.loads import point_load
    from ..model.modal_plant import ModalPlant
    from .material_box import KEY, vertex_models

    out = []
    for vm in vertex_models(ctx.config, ctx.base_dir, ctx.out_dir, ctx.reporter, mech):
        load = point_load(vm["sampled"].mech, marker) if basis.shape[1] else None
        try:
            plant = ModalPlant.from_mechanical(vm["sampled"].mech, h, load=load, force_basis=basis if load is not None else None)
        except InputError as exc:
            raise config_error(f"{KEY} (vertex {vm['vertex'].name})", str(exc)) from None
        out.append((vm["vertex"].name, plant))
    return out


def prepare(ctx: StageContext, progress=None):
    """The search's :class:`~softtrack_cli.tune.evaluate.Problem` and
    :class:`~softtrack_cli.tune.space.SearchSpace` from the config and the upstream artifacts
    (the scenarios shaped once, the robot's and the other models' exact sampled plants).

    Returns
    -------
    problem : Problem
    space : SearchSpace
    context : dict
        ``sampled`` (the robot's :class:`~softtrack_cli.codecs.sampled.SampledModel`),
        ``reduced`` (with its bases), ``coverage``, ``x_star``.

    Raises
    ------
    ConfigError
        No scenario within the tension limits; a malformed other model.
    InputError
        A model without Rayleigh damping (the search runs on the exact modal plant).
    """
    from ..lmi.closed_loop import reference_state_gain
    from ..model.modal_plant import ModalPlant
    from ..model.loads import force_directions, point_load
    from ..simulate.closed_loop import ActuatorLimits
    from ..simulate.scenarios import static_gain
    from ..codecs.model import sampled_from_artifact
    from ..codecs.reduced import reduced_from_payload
    from ..tune.evaluate import Problem
    from .scenario_setup import reference_coverage, shaped_scenarios

    def report(msg: str, frac: float) -> None:
        if progress is not None:
            progress(msg, frac)

    config = ctx.config
    ocfg, ccfg, sim, cert = config.observer, config.controller, config.simulate, config.certify
    sampled = sampled_from_artifact(ctx.inputs["assemble"])
    mech, h = sampled.mech, sampled.h
    reduced_full = reduced_from_payload(ctx.inputs["reduce"])
    r = reduced_full.r
    reduced = replace(reduced_full, V=np.zeros((0, r)), W=np.zeros((0, r)))   # the designs do not use the bases
    bound = ctx.inputs["bound"]
    eta, c = float(bound.read("eta")), float(bound.read("workspace_level"))
    limits = ActuatorLimits.from_mechanical(mech)
    report("shaping the scenarios", 0.0)
    ref_design = _reference_design(reduced, ccfg)
    shaped = shaped_scenarios(config, ctx.base_dir, mech, ref_design, limits, static_gain(mech))
    covered = [s for s in shaped if s.covered]
    if not covered:
        raise config_error("simulate", "the design search needs at least one scenario within the tension limits")
    coverage = reference_coverage(shaped)
    follows = ccfg.reference == "model-following"
    x_star = None
    if follows:
        x_star = coverage["x_star_bound"]
        if cert.s_bar is not None:   # any reference with ‖s*‖ ≤ s̄, as certify covers it
            x_star = float(cert.s_bar) * reference_state_gain(ref_design)
    report("the robot's exact sampled plant", 0.3)
    basis = force_directions([s.scenario.push.force for s in covered if s.scenario.push is not None])
    try:
        load = point_load(mech, sim.marker) if basis.shape[1] else None
    except (InputError, KeyError, ValueError) as exc:
        raise config_error("simulate -> marker", str(exc)) from None
    try:
        robot = ModalPlant.from_mechanical(mech, h, load=load, force_basis=basis if load is not None else None)
    except InputError as exc:
        raise InputError(f"tune: {exc}; the design search runs on the exact modal plant") from None
    report("other models of the robot", 0.5)
    others = _other_plants(ctx, mech, h, basis, sim.marker)
    problem = Problem(
        reduced=reduced, eta=eta, workspace_level=c, limits=limits, robot=robot, others=tuple(others),
        scenarios=tuple(s.scenario for s in covered),
        s_stars=tuple(s.s_star for s in covered) if follows else None,
        shaping=bool(sim.shaping.enabled), s_bar=None if cert.s_bar is None else float(cert.s_bar),
        x_star_bound=x_star, tracked_names=tuple(mech.tracked_names), marker=sim.marker,
        observer_options={"gain_weight": ocfg.gain_tie_break, "margin": ocfg.margin,
                          "dc_gain_rcond_tol": ocfg.dc_gain_rcond_tol, "solver": ocfg.solver},
        controller_options={"reference": ccfg.reference, "chain": ccfg.chain, "pole_choice": ccfg.pole_choice,
                            "pole_factor": ccfg.reference_pole_factor, "uncertainty": ccfg.uncertainty,
                            "weights": dict(ccfg.objective_weights), "structure": ccfg.structure,
                            "feedforward": ccfg.feedforward, "q_d": 0, "margin": ccfg.margin,
                            "solver": ccfg.solver},
        certify_options={"alpha": cert.alpha, "alpha_tol": cert.alpha_tol, "normalisation": cert.normalisation,
                         "variant": cert.variant, "uncertainty": ccfg.uncertainty, "solver": cert.solver,
                         "margin": cert.margin, "with_l1": False},
        loop_options={"anti_windup": sim.anti_windup, "back_calculation_gain": sim.back_calculation_gain},
    )
    context = {"sampled": sampled, "reduced": reduced_full, "coverage": coverage,
               "x_star": x_star}
    return problem, _space(config), context


def problem_for(config_path: Path, out_dir: Path | None = None, reporter=None):
    """:func:`prepare` for a config file whose upstream artifacts are in ``out_dir`` (fresh):
    the search's inputs, for a script or a test that runs :func:`~softtrack_cli.tune.search.search`
    itself."""
    from ..config import load_config
    from ..ui import Reporter
    from . import STAGES, fresh_artifact, out_dir_for

    config, base_dir = load_config(Path(config_path))
    out = out_dir_for(config, Path(config_path), out_dir)
    inputs = {name: fresh_artifact(name, config, base_dir, out) for name in STAGES["tune"].upstream(config)}
    ctx = StageContext(config=config, base_dir=base_dir, out_dir=out,
                       reporter=reporter or Reporter(quiet=True), inputs=inputs)
    return prepare(ctx)


def compute(ctx: StageContext) -> StageOutput:
    from ..lmi.closed_loop import spectral_radius
    from ..tune.cluster import open_runner, requested
    from ..tune.explain import explain
    from ..tune.search import search

    config = ctx.config
    # the CLI passes --workers and --scheduler through the environment (tune/cluster.py)
    options = {"workers": "--workers", "scheduler": "--scheduler"}
    with parameter_keys(options):
        workers, scheduler = requested()
    with ctx.reporter.progress("tune") as progress:
        problem, space, context = prepare(ctx, lambda msg, f: progress(msg, 0.08 * f))
        sampled, reduced_full = context["sampled"], context["reduced"]
        mech = sampled.mech
        coverage, x_star = context["coverage"], context["x_star"]
        eta, c, r = problem.eta, problem.workspace_level, reduced_full.r
        with parameter_keys(options), open_runner(workers, scheduler) as runner:
            runner_text = runner.description
            ctx.reporter.info(f"tune: candidates run on {runner_text}")
            result = search(problem, space, runner,
                            progress=lambda msg, f: progress(msg, 0.08 + 0.85 * f))
        progress("the chosen design on the backward-Euler design model", 0.95)
        chosen, design_radius = _confirm(result, sampled, reduced_full, config.certify,
                                          config.tune.fastest_on, config.tune.tracking_limit,
                                          config.tune.radius_limit)
    reasons = []
    if chosen is None:
        reasons = explain(result, reduced_radius=spectral_radius(reduced_full.A), eta=eta, workspace_level=c,
                          x_star_bound=x_star, order=r, cables=mech.m, measured=len(mech.measured_names))
        if design_radius:
            reasons.insert(0, _design_model_reason(design_radius))
    record = _record(result, chosen, design_radius, reasons, config, coverage)
    payload = _payload(result, chosen, record)

    def write_yaml() -> Path:
        import yaml

        from ..artifacts import write_text_atomic
        from ..codecs.plain import plain

        path = ctx.out_dir / "tune.yaml"
        write_text_atomic(path, yaml.safe_dump(plain(record), sort_keys=False, allow_unicode=True))
        return path

    def plot() -> Path:
        from ..plots import plot_pareto

        evs = result.evaluations
        pushes = [ev.scores["robot"].push_recovery if "robot" in ev.scores else None for ev in evs]
        use_push = any(p is not None for p in pushes)
        speed = [(p if use_push else (ev.scores["robot"].settling if "robot" in ev.scores else None))
                 for p, ev in zip(pushes, evs)]
        front = set(result.front)
        return plot_pareto(ctx.out_dir / "tune_front.png", [ev.max_radius for ev in evs],
                           [np.nan if v is None else v for v in speed], [ev.certified for ev in evs],
                           [i in front for i in range(len(evs))], payload["chosen_index"] if chosen else None,
                           result.models, "push recovery on the robot's plant (s)" if use_push
                           else "point-to-point settling on the robot's plant (s)")

    def summary(reporter) -> None:
        _summary(reporter, record, result)
        cpu = _cpu(result)
        reporter.info(f"tune: CPU time of the tasks: LMIs {cpu['lmi_cpu_s']:.1f} s, checks {cpu['checks_cpu_s']:.1f} s "
                      f"(wall {result.wall_time_s:.1f} s; {runner_text})")

    failure = None
    if chosen is None:
        failure = DesignImpossibleError(
            "tune: no candidate is certified for the robot:\n" + "\n".join(f"  - {x.text()}" for x in reasons))
    return StageOutput(payload=payload, summary=summary, side_files=[write_yaml, plot], failure=failure,
                       timings={"search_s": result.wall_time_s, **_cpu(result)})


def _cpu(result) -> dict[str, float]:
    """CPU seconds of the search's tasks (the LMIs, the checks), whatever ran beside them."""
    return {"lmi_cpu_s": float(sum(d.cpu_seconds for d in result.designs.values())),
            "checks_cpu_s": float(sum(ev.cpu_seconds for ev in result.evaluations))}


def _confirm(result, sampled, reduced_full, cert, fastest_on, tracking_limit=None, radius_limit=None):
    """The fastest certified candidate whose loop is also stable on the backward-Euler design
    model (ARPACK, as ``certify``), trying the certified ones in order; and the radii found."""
    from ..lmi.fullorder import full_order_spectral_radius
    from ..tune.evaluate import loop_of
    from ..tune.pareto import fastest_key

    radii = {}
    certified = sorted((ev for ev in result.evaluations if ev.certified),
                       key=lambda ev: fastest_key(ev, result.models, fastest_on, tracking_limit, radius_limit))
    if not certified:
        return None, radii
    plant = sampled.design_system()
    mech = sampled.mech
    for ev in certified:
        obs, ctl = result.designs[ev.observer], result.designs[ev.controller]
        design = loop_of(reduced_full, obs.gains, ctl.gains)
        rho = float(full_order_spectral_radius(design, plant, mech.C_m, mech.C_t, k=cert.arpack_k,
                                               tol=cert.arpack_tol).spectral_radius)
        radii[ev.key] = rho
        if rho < 1.0:
            return ev, radii
    return None, radii


def _design_model_reason(radii):
    from ..tune.explain import Reason

    best = min(radii.values())
    return Reason("design model", f"every certified candidate is unstable on the backward-Euler full model "
                  f"(nearest ρ = {best:.4f})", "slower decay rates, or reduce.design: zoh", best)


def _figures(ev, models) -> dict:
    from ..tune.pareto import OBJECTIVES, objectives

    obj = objectives(ev, models)
    out = {name: float(v) for name, v in zip(OBJECTIVES, obj)}
    out["radii"] = {k: float(v) for k, v in ev.radii.items()}
    out["certified"] = bool(ev.certified)
    per = {}
    for name, s in ev.scores.items():
        per[name] = {"push_recovery_s": s.push_recovery, "settling_s": s.settling, "rms_percent": s.rms_percent,
                     "max_abs_u": float(s.max_abs_u), "saturation": float(s.saturation)}
    out["models"] = per
    return out


def _record(result, chosen, design_radius, reasons, config, coverage) -> dict:
    """``tune.yaml``'s content (docs/artifacts.md): the choice, its figures, the front, the reasons.
    Nothing in it depends on where the candidates ran."""
    from ..tune.pareto import fastest_key

    models = result.models
    front = []
    on = config.tune.fastest_on
    for i in sorted(result.front, key=lambda i: fastest_key(result.evaluations[i], models, on,
                                                            config.tune.tracking_limit, config.tune.radius_limit)):
        ev = result.evaluations[i]
        front.append({"observer": ev.observer.keys(), "controller": ev.controller.keys(), **_figures(ev, models)})
    n_cert = sum(ev.certified for ev in result.evaluations)
    record: dict[str, Any] = {
        "found": chosen is not None,
        "chosen": None if chosen is None else {"observer": chosen.observer.keys(), "controller": chosen.controller.keys()},
        "chosen_figures": None if chosen is None else {
            **_figures(chosen, models), "design_model_radius": design_radius.get(chosen.key)},
        "fastest": {"robot": "among the certified candidates: the smallest push recovery on the robot's plant, then "
                             "the smallest worst point-to-point settling over the models, then the smallest worst push "
                             "recovery on the other models, then the smallest largest spectral radius",
                    "every-model": "among the certified candidates: the smallest push recovery worst over every model, "
                                   "then the smallest worst settling, then the smallest largest spectral radius"}[on]
                   + ("" if config.tune.tracking_limit is None else
                      f"; the candidates that recover the push and settle on every model and keep the tip within "
                      f"{config.tune.tracking_limit:g} % RMS of the wanted trajectories there come first")
                   + ("" if config.tune.radius_limit is None else
                      f"; so do those whose largest spectral radius over the models is at most {config.tune.radius_limit:g}"),
        "reasons": [{"condition": x.condition, "nearest": x.nearest, "relax": x.relax} for x in reasons],
        "models": list(models),
        "candidates": len(result.evaluations), "certified": int(n_cert),
        "lmi_designs": len(result.designs),
        "lmi_failures": sum(d.error is not None for d in result.designs.values()),
        "rounds": list(result.rounds),
        "front": front,
        "covers": {"s_bar": coverage["s_bar"], "x_star_bound": coverage["x_star_bound"],
                   "scenarios": coverage["covered"]},
        "law": config.controller.reference,
    }
    return record


def _payload(result, chosen, record) -> dict:
    from ..tune.pareto import OBJECTIVES, objectives

    evs = result.evaluations
    models = result.models
    obj = np.array([objectives(ev, models) for ev in evs], float).reshape(len(evs), len(OBJECTIVES))
    radii = np.array([[ev.radii.get(name, np.nan) for name in models] for ev in evs], float).reshape(len(evs), len(models))
    payload: dict[str, Any] = {
        "found": bool(chosen is not None),
        "chosen_json": json.dumps(record["chosen"], sort_keys=True),
        "record_json": json.dumps(_jsonable(record), sort_keys=True),
        "models": list(models),
        "objective_names": list(OBJECTIVES),
        "candidates": {
            "observer_decay_rate": np.array([ev.observer.decay_rate for ev in evs], float),
            "disturbance_order": np.array([ev.observer.disturbance_order for ev in evs], np.int64),
            "observer_gain_bound": np.array([ev.observer.gain_bound for ev in evs], float),
            "controller_decay_rate": np.array([ev.controller.decay_rate for ev in evs], float),
            "controller_gain_bound": np.array([ev.controller.gain_bound for ev in evs], float),
            "effort_penalty": np.array([ev.controller.effort_penalty for ev in evs], float),
            "condition_bound": np.array([ev.controller.condition_bound for ev in evs], float),
            "reference_pole_factor": np.array([np.nan if ev.controller.reference_pole_factor is None
                                               else ev.controller.reference_pole_factor for ev in evs], float),
            "objectives": obj, "spectral_radii": radii,
            "manifold_ratio": np.array([ev.manifold_ratio for ev in evs], float),
            "certified": np.array([ev.certified for ev in evs], bool),
            "error": [ev.error or "" for ev in evs] or [""],
        },
        "front": np.array(result.front, np.int64),
        "chosen_index": int(next((i for i, ev in enumerate(evs) if chosen is not None and ev.key == chosen.key), -1)),
    }
    if chosen is not None:
        obs, ctl = result.designs[chosen.observer].gains, result.designs[chosen.controller].gains
        payload["chosen_gains"] = {"K_o": obs.K_o, "L": ctl.L, "L_star": ctl.L_star, "L_i": ctl.L_i}
    return payload


def _jsonable(obj):
    from ..codecs.plain import plain

    out = plain(obj)
    if isinstance(out, float) and not math.isfinite(out):
        return None
    if isinstance(out, dict):
        return {k: _jsonable(v) for k, v in out.items()}
    if isinstance(out, list):
        return [_jsonable(v) for v in out]
    return out


def _fmt(v, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "—"
    if not math.isfinite(v):
        return "∞"
    return f"{v:.{digits}g}{unit}"


def _summary(reporter, record: dict, result) -> None:
    reporter.info(
        f"tune: {record['candidates']} candidates from {record['lmi_designs']} LMI designs "
        f"({record['lmi_failures']} failed), {record['certified']} certified for the robot, in "
        f"{len(record['rounds'])} rounds, {result.wall_time_s:.1f} s; models: {', '.join(record['models'])}")
    rows = []
    for f in record["front"][:FRONT_ROWS_SHOWN]:
        o, c = f["observer"], f["controller"]
        rows.append([f"{o['decay_rate']:.4g}", str(o["disturbance_order"]), f"{o['gain_bound']:.3g}",
                     f"{c['decay_rate']:.4g}", f"{c['gain_bound']:.3g}", f"{c['effort_penalty']:.3g}",
                     f"{c['condition_bound']:.0e}", _fmt(f["push"]), _fmt(f["push_models"]), _fmt(f["settling"]),
                     _fmt(f["tracking"]), _fmt(100 * f["manifold"]), _fmt(f["radius"], "", 4),
                     "yes" if f["certified"] else "no"])
    more = len(record["front"]) - len(rows)
    reporter.table(f"Pareto front ({len(record['front'])} designs{f', first {len(rows)} shown' if more > 0 else ''}; "
                   "push: recovery on the robot, s; other: the worst on the other models; settle: worst over the "
                   "models, s; RMS: % of the size; M/c: manifold, % of c)",
                   ["α_o", "q_d", "κ", "α_c", "κ_c", "ρ_u", "x̄", "push", "other", "settle", "RMS", "M/c", "ρ max",
                    "cert"],
                   rows)
    if record["found"]:
        ch, fig = record["chosen"], record["chosen_figures"]
        reporter.info(
            f"tune: chosen (the fastest certified): observer {ch['observer']}, controller {ch['controller']}; "
            f"push recovered in {_fmt(fig['push'], ' s')}"
            + (f" (other models {_fmt(fig['push_models'], ' s')})" if len(record["models"]) > 1 else "") + ", "
            f"settling {_fmt(fig['settling'], ' s')}, RMS {_fmt(fig['tracking'], ' %')}, "
            f"manifold {_fmt(100 * fig['manifold'], ' %')} of c, ρ "
            + ", ".join(f"{k} {v:.4f}" for k, v in fig["radii"].items())
            + f", design model {fig['design_model_radius']:.4f}")
    else:
        reporter.info("tune: NO candidate is certified for the robot")


register(
    Stage(
        name="tune",
        help=STAGE_HELP["tune"],
        sections=lambda config: ("observer", "controller", "certify", "tune", "simulate", "material.uncertainty"),
        upstream=lambda config: ("assemble", "reduce", "bound"),
        input_files=lambda config, base: _trajectory_files(config, base),
        compute=compute,
        outcome=lambda artifact: None if bool(artifact.read("found")) else DesignImpossibleError(
            f"tune: no candidate is certified for the robot; see {artifact.path.with_suffix('.yaml').name}"),
    )
)

