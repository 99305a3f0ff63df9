"""The config's scenarios and trajectories, built and shaped once for ``simulate`` and ``certify``.

Both stages need the same wanted trajectories and the same shaped reference inputs: simulate
runs them, certify covers them (the model-following certificate bounds ``‖x_r*‖`` by the shaped
reference states, and ``s̄`` is the largest shaped ``‖s*‖``). Before any simulation every
shaped input is checked against the tension limits: a trajectory that needs more than the
cables can give is refused with its first sample and cable (exit 2), or reported as a warning
when it allows saturation (the beyond-workspace experiment always does).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import PipelineConfig
from ..errors import InputError
from . import config_error

#: The longest minimum-jerk move ``move_time: auto`` considers, s: beyond it a point-to-point
#: target is unreachable for other reasons than speed, and the shaping says so.
AUTO_MOVE_TIME_MAX = 5.0
#: The shortest, in periods: a one-period "move" is a step of the reference.
AUTO_MOVE_MIN_PERIODS = 2


@dataclass(frozen=True)
class ShapedScenario:
    """A scenario with its reference input.

    Attributes
    ----------
    scenario : Scenario
    s_star : (T, m_s) float
    shaped : Shaped or None
        The shaping record (None for an unshaped reference: the paper's variants).
    warning : str or None
        Why it may saturate (the scenario allows it).
    """

    scenario: object
    s_star: np.ndarray
    shaped: object | None
    warning: str | None = None

    @property
    def covered(self) -> bool:
        """Whether the certificate covers it: its reference stays within the limits."""
        return not self.scenario.allow_saturation


def _resolve(base_dir: Path, path: Path) -> Path:
    path = Path(path)
    return path if path.is_absolute() else (base_dir / path)


def trajectory_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    """The files of the ``file`` trajectories (inputs of simulate and certify: provenance)."""
    return [_resolve(base_dir, t.path) for t in config.simulate.trajectories if t.kind == "file"]


def trajectory_scenarios(config: PipelineConfig, base_dir: Path, names, h: float) -> list:
    """The ``simulate.trajectories`` of the config as scenarios (in config order)."""
    from ..simulate import trajectories as tr
    from ..simulate.scenarios import trajectory_scenario
    from ..trajectory_io import read_trajectory

    out = []
    for i, spec in enumerate(config.simulate.trajectories):
        key = f"simulate -> trajectories -> [{i}] ({spec.name})"
        common = dict(lead=spec.lead, lead_in=spec.lead_in, name=spec.name,
                      allow_saturation=spec.allow_saturation)
        try:
            if spec.kind == "sine":
                path, start = tr.sine_path(spec.amplitude, spec.frequency, spec.duration, h, centre=spec.centre)
                sc = trajectory_scenario(names, spec.axes, path, h, start_state=start,
                                         amplitude=spec.amplitude, info={"kind": "sine", "frequency": spec.frequency},
                                         **common)
            elif spec.kind == "circle":
                path, start = tr.circle_path(spec.radius, spec.period, spec.repetitions, h, centre=spec.centre)
                sc = trajectory_scenario(names, spec.axes, path, h, start_state=start, amplitude=spec.radius,
                                         info={"kind": "circle", "period": spec.period}, **common)
            elif spec.kind == "figure8":
                path, start = tr.figure8_path(spec.size, spec.period, spec.repetitions, h, centre=spec.centre)
                sc = trajectory_scenario(names, spec.axes, path, h, start_state=start,
                                         amplitude=float(max(spec.size)),
                                         info={"kind": "figure8", "period": spec.period}, **common)
            elif spec.kind == "minimum-jerk":
                path = tr.move_path(np.zeros(len(spec.axes)), spec.target, spec.move_time, spec.hold, h)
                sc = trajectory_scenario(names, spec.axes, path, h, amplitude=float(np.linalg.norm(spec.target)),
                                         info={"kind": "minimum-jerk", "move_time": spec.move_time}, **common)
            elif spec.kind == "waypoints":
                pts = np.asarray(spec.points, float)
                path = tr.waypoint_path(pts, h, times=spec.times, max_speed=spec.max_speed,
                                        max_acceleration=spec.max_acceleration)
                sc = trajectory_scenario(names, spec.axes, path, h, start_state=(pts[0], 0 * pts[0], 0 * pts[0]),
                                         info={"kind": "waypoints"}, **common)
            else:  # file
                fpath = _resolve(base_dir, spec.path)
                t, cols = read_trajectory(fpath, fmt=spec.format, time_column=spec.time_column,
                                          time_unit=spec.units.time, length_unit=spec.units.length,
                                          group=spec.group)
                unknown = [c for c in cols if c not in names]
                if unknown:
                    raise InputError(f"{fpath}: column {unknown[0]!r} is not a tracked output "
                                     f"(tracked: {list(names)})")
                if not cols:
                    raise InputError(f"{fpath}: no output column besides {spec.time_column!r}")
                axes = list(cols)
                Y = np.column_stack([cols[a] for a in axes])
                path = tr.resample(t, Y, h, where=str(fpath))
                v0 = (path[1] - path[0]) / h if path.shape[0] > 1 else 0 * path[0]
                sc = trajectory_scenario(names, axes, path, h, start_state=(path[0], v0, 0 * path[0]),
                                         info={"kind": "file", "path": str(fpath), "samples": int(t.size)},
                                         **common)
        except InputError as exc:
            raise config_error(key, str(exc)) from None
        out.append(sc)
    return out


def scaled_simulate_section(config: PipelineConfig, mech, G, limits):
    """``simulate`` with the built-in scenarios the config leaves unset scaled to this robot.

    A config that does not write ``point_to_point``, ``push`` or ``sinusoid`` gets targets at
    a tenth of its quasi-static reach (simulate/scenarios.py ``robot_scaled_targets``), not the
    trunk's 5 mm: a robot whose reach is elsewhere never starts with unreachable targets.
    """
    from ..model.loads import point_load
    from ..simulate.scenarios import robot_scaled_targets

    cfg = config.simulate
    unset = {"point_to_point", "push", "sinusoid"} - set(cfg.model_fields_set)
    unset = {k for k in unset if getattr(cfg, k) is not None}
    if not unset:
        return cfg, None
    compliance = None
    try:
        from ..linsolve import factorize
        import scipy.sparse as sp

        Lf = point_load(mech)
        fac = factorize(sp.csc_matrix(mech.K), spd=True)
        compliance = np.asarray(Lf.T @ np.asarray(fac.solve(Lf.toarray())).reshape(mech.n, 3))
    except InputError:
        pass
    scale = robot_scaled_targets(G, limits, list(mech.tracked_names), compliance)
    updates = {}
    if "point_to_point" in unset:
        updates["point_to_point"] = cfg.point_to_point.model_copy(update={"targets": [tuple(t) for t in scale["targets"]]})
    if "push" in unset:
        upd = {"target": tuple(scale["push_target"])}
        if scale["push_force"] is not None:
            upd["force"] = tuple(scale["push_force"])
        updates["push"] = cfg.push.model_copy(update=upd)
    if "sinusoid" in unset:
        updates["sinusoid"] = cfg.sinusoid.model_copy(update={"amplitude": scale["amplitude"], "axis": scale["axis"]})
    return cfg.model_copy(update=updates), scale


def builtin_scenarios(config: PipelineConfig, names, h: float, G, limits, move_times: dict,
                      section=None) -> list:
    """The built-in scenarios (point to point, push, sinusoid, beyond the workspace)."""
    from ..simulate.scenarios import beyond_workspace, point_to_point, push_on_target, sinusoid

    cfg = config.simulate if section is None else section
    out = []
    try:
        if cfg.point_to_point is not None:
            p = cfg.point_to_point
            out.append(point_to_point(names, np.asarray(p.targets, dtype=float), h, hold=p.hold, lead=p.lead,
                                      move_time=move_times.get("point-to-point")))
        if cfg.push is not None:
            p = cfg.push
            out.append(push_on_target(names, np.asarray(p.target, dtype=float), np.asarray(p.force, dtype=float), h,
                                      settle=p.settle, duration=p.duration, after=p.after,
                                      move_time=move_times.get("push")))
        if cfg.sinusoid is not None:
            p = cfg.sinusoid
            if p.frequency >= 0.5 / h:
                raise config_error("simulate -> sinusoid -> frequency", f"must be below the Nyquist frequency {0.5 / h:g} Hz")
            out.append(sinusoid(names, p.amplitude, p.frequency, h, duration=p.duration, axis=p.axis, lead=p.lead))
        if cfg.beyond_workspace is not None:
            p = cfg.beyond_workspace
            sc = beyond_workspace(names, G, limits, np.asarray(p.direction, dtype=float), h, factor=p.factor, hold=p.hold)
            from dataclasses import replace

            out.append(replace(sc, allow_saturation=True))
    except (InputError, ValueError) as exc:
        raise config_error("simulate", str(exc)) from None
    return out


def _violation_text(sh, scenario, cable_names, h) -> str:
    k, j, excess = sh.violation
    return (f"needs {cable_names[j]} {'below' if sh.s_star[k, j] < 0 else 'above'} its tension "
            f"range by {excess:.3g} N at t = {k * h:.2f} s (sample {k}); shaped input {sh.method}")


def auto_move_time(build, design, limits, margin: float, internal, h: float) -> float:
    """The shortest minimum-jerk move (whole periods, at least two) whose shaped input stays
    within the limits with the margin; ``build(move_time)`` gives the scenario.

    Raises
    ------
    InputError
        No move up to :data:`AUTO_MOVE_TIME_MAX` stays within the limits (the target is out of
        the quasi-static workspace, or needs more than the cables give).
    """
    from ..lmi.shaping import first_violation
    from ..simulate.scenarios import shape_reference

    def ok(n: int) -> bool:
        sc = build(n * h)
        sh = shape_reference(design, sc.wanted, limits, internal=internal, margin=margin)
        return first_violation(sh.s_star, (limits.u_min, limits.u_max), margin * 0.999) is None

    n_max = max(AUTO_MOVE_MIN_PERIODS, int(np.ceil(AUTO_MOVE_TIME_MAX / h)))
    n = AUTO_MOVE_MIN_PERIODS
    while n <= n_max and not ok(n):
        n = n + 1 if n < 16 else int(np.ceil(n * 1.25))
    if n > n_max:
        raise InputError(f"no minimum-jerk move up to {AUTO_MOVE_TIME_MAX:g} s keeps the shaped "
                         "tensions within their limits: a target lies outside the quasi-static "
                         "workspace; move it or widen the tension range")
    return n * h


def shaped_scenarios(config: PipelineConfig, base_dir: Path, mech, design, limits, G) -> list[ShapedScenario]:
    """Every scenario of the config with its reference input, checked against the limits.

    Raises
    ------
    ConfigError
        A scenario (or trajectory) whose shaped input leaves the tension limits, unless it
        allows saturation; a malformed trajectory.
    """
    from ..simulate.scenarios import (internal_rows, point_to_point, push_on_target,
                                      reference_input, reference_kind, shape_reference)

    cfg, _ = scaled_simulate_section(config, mech, G, limits)
    h = float(design.reduced.h)
    names = list(mech.tracked_names)
    kind = reference_kind(design)
    shaped_kind = kind == "model-following" or (kind == "decoupled" and cfg.shaping.enabled)
    internal = internal_rows(mech) if (kind == "model-following" and cfg.shaping.internal_rows) else ()
    margin = float(cfg.shaping.tension_margin)
    move_times: dict[str, float | None] = {}
    for key, spec in (("point-to-point", cfg.point_to_point), ("push", cfg.push)):
        if spec is None:
            continue
        mt = spec.move_time
        if mt == "auto":
            if kind != "model-following":
                mt = None                      # the paper's law: steps
            else:
                if key == "point-to-point":
                    build = lambda T, p=spec: point_to_point(names, np.asarray(p.targets, float), h,  # noqa: E731
                                                             hold=p.hold, lead=p.lead, move_time=T)
                else:
                    build = lambda T, p=spec: push_on_target(names, np.asarray(p.target, float),  # noqa: E731
                                                             np.asarray(p.force, float), h, settle=p.settle,
                                                             duration=p.duration, after=p.after, move_time=T)
                try:
                    mt = auto_move_time(build, design, limits, margin, internal, h)
                except InputError as exc:
                    raise config_error(f"simulate -> {key.replace('-', '_')} -> move_time", str(exc)) from None
        move_times[key] = mt
    scenarios = builtin_scenarios(config, names, h, G, limits, move_times, section=cfg)
    scenarios += trajectory_scenarios(config, base_dir, names, h)
    out = []
    for sc in scenarios:
        if not shaped_kind:
            out.append(ShapedScenario(sc, reference_input(design, sc.wanted, limits, kind, shaping=False), None))
            continue
        try:
            sh = shape_reference(design, sc.wanted, limits, internal=internal, margin=margin)
        except InputError as exc:
            raise config_error(f"simulate -> {sc.name}", str(exc)) from None
        warning = None
        if sh.violation is not None:
            text = f"{sc.name}: {_violation_text(sh, sc, mech.cable_names, h)}"
            if not sc.allow_saturation:
                raise config_error(f"simulate -> {sc.name}",
                                   f"{text}; slow it down, shrink it, widen the tension range, or set "
                                   "allow_saturation: true to run it saturated")
            warning = text
        out.append(ShapedScenario(sc, sh.s_star, sh, warning))
    return out


def reference_coverage(shaped: list[ShapedScenario]) -> dict:
    """What the certificate must cover: the largest ``‖s*‖`` and ``‖x_r*‖`` over the covered
    scenarios, and which scenario sets each (s̄ and X̄* of method.md §6b)."""
    s_bar, s_who, x_bar, x_who = 0.0, None, 0.0, None
    for item in shaped:
        if not item.covered:
            continue
        s = float(np.max(np.linalg.norm(item.s_star, axis=1))) if item.s_star.size else 0.0
        if s > s_bar:
            s_bar, s_who = s, item.scenario.name
        if item.shaped is not None:
            x = float(np.max(np.linalg.norm(item.shaped.x_star, axis=1)))
            if x > x_bar:
                x_bar, x_who = x, item.scenario.name
    return {"s_bar": s_bar, "s_bar_set_by": s_who, "x_star_bound": x_bar, "x_star_set_by": x_who,
            "covered": [i.scenario.name for i in shaped if i.covered],
            "not_covered": [i.scenario.name for i in shaped if not i.covered]}
