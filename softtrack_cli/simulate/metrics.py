"""Metrics of a simulated scenario, per tracked output (method.md §8, Section VI-G).

With the wanted output ``w_k``, the plant's tracked output ``y_k`` and the reference model's
output ``y*_k`` (samples ``t_k = k h``), per axis:

- ``rms_error``: ``sqrt(mean_k (y_k − w_k)²)`` over the whole run;
- ``rms_error_reference``: the same against ``y*_k`` (the paper's red curves: how well the
  plant follows the reference model, whose lag is wanted);
- constant segments of ``w``: for each segment of at least :data:`STEADY_WINDOW` s, the move
  into it starts where the previous constant stretch of ``w`` ends (at the segment start for a
  step; where a minimum-jerk move leaves the previous target), ``Δ`` is the change of ``w``
  over the move, and

  - ``steady_state_error``: ``|mean (y − w)|`` over the last ``steady_window`` s of the
    segment, the largest over segments (for a run without such segments, e.g. a sinusoid,
    the RMS error over the run's last ``steady_window`` s);
  - ``settling_time``: the time from the move's start until ``|y − w|`` (``w`` the
    segment's target) stays within ``band · |Δ|`` for the rest of the segment, ``|Δ|`` the
    largest change over the axes (the 2 % band of the move; an axis that does not move must
    stay within 2 % of the move of the others), the largest over segments;
  - ``overshoot``: ``max (y − w) sign(Δ_axis) / |Δ_axis|`` from the move's start (≥ 0), for
    the axes that move (``|Δ_axis| > MOVING_AXIS_RTOL |Δ|``), the largest over segments;

- per cable: the fraction of the samples at a tension limit, and the peak tension
  ``max_k λ_k`` (N);
- the manifold: ``max_k ‖x_r,k‖²`` against a given radius² (the certified invariant manifold
  (41), in the reduced model's coordinates);
- a push: the largest tip deviation ``‖y_tip − w_tip‖`` from the push start, and the
  recovery time from the release until ``‖y_tip − w_tip‖`` stays below the tolerance;
- the tip as a whole, from a given sample on (the trajectory proper, after its lead-in):
  ``tip_rms_error = sqrt(mean_k ‖y_tip,k − w_tip,k‖²)`` against the wanted trajectory, and the
  same for the reference model's output against the wanted one (``reference_rms_error``, the
  lag of the reference) and for the tip against the reference output (``tip_rms_error_
  reference``: how far the loop trails its own reference); and the tip's reach
  ``max_k ‖y_tip,k‖`` over the whole run, its largest distance from the equilibrium (beyond
  the workspace: how far the robot got).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..model.loads import Push
from .closed_loop import ClosedLoopResult

#: Settling band: 2 % of the move (the issue's 2 % settling time).
SETTLING_BAND = 0.02

#: Default averaging window of the steady-state error, s: 5 samples at 25 Hz, long enough to
#: average the noise, short enough to sit after any settling.
STEADY_WINDOW = 0.2

#: An axis moves in a segment when its step exceeds this fraction of the largest step.
MOVING_AXIS_RTOL = 1e-3

#: Default push recovery tolerance, as a fraction of the peak tip deviation of the push.
RECOVERY_RTOL = 0.02

#: Two wanted samples are the same constant value below this difference (m).
SEGMENT_TOL = 1e-12


@dataclass(frozen=True)
class AxisMetrics:
    """Metrics of one tracked output (units of the output: m for the tip rows; s)."""

    name: str
    rms_error: float
    rms_error_reference: float | None
    max_error: float
    steady_state_error: float
    settling_time: float | None
    overshoot: float | None


@dataclass(frozen=True)
class PushMetrics:
    """Push rejection: peak tip deviation (m) and recovery time from the release (s)."""

    peak_deviation: float
    recovery_tolerance: float
    recovery_time: float | None
    recovered: bool


@dataclass(frozen=True)
class ScenarioMetrics:
    """Every metric of one run (see the module docstring).

    Attributes
    ----------
    axes : tuple of AxisMetrics
    saturation_fraction : (m,) tuple of float
        Fraction of the samples at ``λ_min`` or ``λ_max``, per cable.
    peak_tension : (m,) tuple of float, N
        ``max_k λ_k`` per cable (empty for a run without inputs).
    max_abs_u : float, N
        Largest applied ``|u|``.
    max_reduced_state_sq : float or None
        ``max_k ‖x_r,k‖²``.
    manifold_radius_sq : float or None
        The radius² it is compared with.
    within_manifold : bool or None
    push : PushMetrics or None
    finite : bool
        Every output finite (a diverged run has inf/nan).
    tip_rms_error, reference_rms_error, tip_rms_error_reference : float or None, m
        From the judged start on (module docstring); None without tip rows.
    judged_from : float, s
        Where those RMS errors start.
    tip_reach : float or None, m
        ``max_k ‖y_tip,k‖`` over the run; None without tip rows.
    """

    axes: tuple[AxisMetrics, ...]
    saturation_fraction: tuple[float, ...]
    max_abs_u: float
    max_reduced_state_sq: float | None
    manifold_radius_sq: float | None
    within_manifold: bool | None
    push: PushMetrics | None
    finite: bool
    tip_rms_error: float | None = None
    reference_rms_error: float | None = None
    tip_rms_error_reference: float | None = None
    judged_from: float = 0.0
    peak_tension: tuple[float, ...] = ()
    tip_reach: float | None = None

    def axis(self, name: str) -> AxisMetrics:
        """The metrics of one output by name."""
        for a in self.axes:
            if a.name == name:
                return a
        raise KeyError(name)

    def to_dict(self) -> dict:
        """Plain Python types (for ``metrics.yaml``)."""
        out = asdict(self)
        out["axes"] = {a["name"]: {k: v for k, v in a.items() if k != "name"} for a in out["axes"]}
        out["saturation_fraction"] = list(self.saturation_fraction)
        out["peak_tension"] = list(self.peak_tension)
        return out


def constant_segments(wanted: np.ndarray, tol: float = SEGMENT_TOL) -> list[tuple[int, int]]:
    """Maximal runs ``[k0, k1)`` of samples where ``wanted`` is constant (all axes)."""
    W = np.asarray(wanted, float)
    change = np.flatnonzero(np.any(np.abs(np.diff(W, axis=0)) > tol, axis=1)) + 1
    bounds = [0, *change.tolist(), W.shape[0]]
    return [(bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1) if bounds[i + 1] > bounds[i]]


def settling_time(err: np.ndarray, band: float, h: float) -> float | None:
    """Time (s) from the first sample until ``|err|`` stays within ``band`` (None: never)."""
    outside = np.flatnonzero(np.abs(err) > band)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == err.size - 1:
        return None
    return (last + 1) * h


def push_metrics(result: ClosedLoopResult, wanted: np.ndarray, tip: Sequence[int],
                 push: Push, tolerance: float | None = None,
                 rtol: float = RECOVERY_RTOL) -> PushMetrics:
    """Peak tip deviation after the push start and the recovery time after the release.

    Parameters
    ----------
    tip : sequence of int
        Rows of the tip coordinates among the tracked outputs.
    tolerance : float or None, m
        Recovery tolerance on ``‖y_tip − w_tip‖``; None: ``rtol`` × the peak deviation.
    """
    h = result.h
    e = np.linalg.norm(result.y_t[:, tip] - wanted[:, tip], axis=1)
    k0 = int(round(push.start / h))
    k1 = int(round(push.end / h))
    peak = float(e[k0:].max()) if k0 < e.size else 0.0
    tol = rtol * peak if tolerance is None else float(tolerance)
    after = e[k1:]
    ts = settling_time(after, tol, h) if after.size else None
    return PushMetrics(peak_deviation=peak, recovery_tolerance=tol, recovery_time=ts,
                       recovered=ts is not None)


def scenario_metrics(
    result: ClosedLoopResult,
    wanted: np.ndarray,
    names: Sequence[str],
    *,
    push: Push | None = None,
    manifold_radius_sq: float | None = None,
    band: float = SETTLING_BAND,
    steady_window: float = STEADY_WINDOW,
    recovery_tolerance: float | None = None,
    tip_marker: str = "tip",
    judged_from: int = 0,
) -> ScenarioMetrics:
    """Compute the metrics of one run (module docstring).

    Parameters
    ----------
    result : ClosedLoopResult
    wanted : (T+1, p_t) float
        The wanted tracked outputs (``Scenario.wanted``).
    names : sequence of str
        Tracked output names.
    push : Push or None
    manifold_radius_sq : float or None
        The certified ``‖x_r‖²`` bound; needs ``result.x_r``.
    band : float
        Settling band as a fraction of the move.
    steady_window : float, s
    recovery_tolerance : float or None, m
    tip_marker : str
    judged_from : int
        First sample of the tip RMS errors (the trajectory after its lead-in).

    Returns
    -------
    ScenarioMetrics
    """
    W = np.asarray(wanted, float)
    Y = result.y_t
    if W.shape != Y.shape:
        raise InputError(f"wanted has shape {W.shape}, the run's tracked outputs {Y.shape}")
    if len(names) != W.shape[1]:
        raise InputError(f"{len(names)} names for {W.shape[1]} tracked outputs")
    h = result.h
    E = Y - W
    n_win = max(1, int(round(steady_window / h)))
    all_segments = constant_segments(W)
    # each long constant segment, with the start of the move into it: the end of the
    # previous constant stretch (the segment's own start for a step)
    segments = []
    for i, (a, b) in enumerate(all_segments):
        if b - a < n_win:
            continue
        a0 = a                              # a step: the move is the jump into sample a
        if i > 0 and all_segments[i - 1][1] - all_segments[i - 1][0] == 1:
            j = i - 1
            while j > 0 and all_segments[j][1] - all_segments[j][0] == 1:
                j -= 1                      # single samples: a move's changing stretch
            # the move leaves the previous target at the last sample that holds it
            a0 = max(all_segments[j][1] - 1, 0) if all_segments[j][1] - all_segments[j][0] > 1 \
                else all_segments[j][0]
        segments.append((a0, a, b))
    axes = []
    for j, name in enumerate(names):
        rms = float(np.sqrt(np.mean(E[:, j] ** 2)))
        rms_ref = None if result.y_ref is None else float(np.sqrt(np.mean((Y[:, j] - result.y_ref[:, j]) ** 2)))
        sse, ts, ov = [], [], []
        for a0, a, b in segments:
            sse.append(abs(float(np.mean(E[b - n_win:b, j]))))
            before = (W[a0 - 1] if a0 > 0 else np.zeros_like(W[a])) if a0 == a else W[a0]
            step = W[a] - before
            big = float(np.max(np.abs(step)))
            if big <= SEGMENT_TOL:
                continue
            Ef = Y[a0:b, j] - W[a, j]          # against the segment's target, from the move start
            t_j = settling_time(Ef, band * big, h)
            ts.append(np.inf if t_j is None else t_j)
            if abs(step[j]) > MOVING_AXIS_RTOL * big:
                ov.append(max(0.0, float(np.max(Ef * np.sign(step[j]))) / abs(step[j])))
        if sse:
            steady = max(sse)
        else:
            steady = float(np.sqrt(np.mean(E[-n_win:, j] ** 2)))
        settle = None if not ts else (None if np.isinf(max(ts)) else float(max(ts)))
        axes.append(AxisMetrics(name=name, rms_error=rms, rms_error_reference=rms_ref,
                                max_error=float(np.max(np.abs(E[:, j]))), steady_state_error=steady,
                                settling_time=settle, overshoot=max(ov) if ov else None))
    tip_rows = [i for i, n in enumerate(names) if n.startswith(f"{tip_marker}.")]
    k0 = int(max(0, min(judged_from, W.shape[0] - 1)))
    tip_rms = ref_rms = tip_ref_rms = reach = None
    if tip_rows:
        reach = float(np.max(np.linalg.norm(Y[:, tip_rows], axis=1)))
        def _rms(D):
            return float(np.sqrt(np.mean(np.sum(D[k0:, tip_rows] ** 2, axis=1))))
        tip_rms = _rms(E)
        if result.y_ref is not None:
            ref_rms = _rms(result.y_ref - W)
            tip_ref_rms = _rms(Y - result.y_ref)
    sat = tuple(float(x) for x in np.mean(result.saturation != 0, axis=0))
    max_xr = None if result.x_r is None else float(np.max(np.sum(result.x_r ** 2, axis=1)))
    within = None
    if manifold_radius_sq is not None:
        if max_xr is None:
            raise InputError("the manifold check needs the plant's reduced state (build the plant with W=)")
        within = bool(max_xr <= manifold_radius_sq)
    pm = None
    if push is not None:
        tip = [i for i, n in enumerate(names) if n.startswith(f"{tip_marker}.")]
        if not tip:
            raise InputError(f"push metrics need {tip_marker}.x/.y/.z among the tracked outputs")
        pm = push_metrics(result, W, tip, push, recovery_tolerance)
    return ScenarioMetrics(axes=tuple(axes), saturation_fraction=sat,
                           max_abs_u=float(np.max(np.abs(result.u))) if result.u.size else 0.0,
                           max_reduced_state_sq=max_xr, manifold_radius_sq=manifold_radius_sq,
                           within_manifold=within, push=pm,
                           finite=bool(np.all(np.isfinite(Y))), tip_rms_error=tip_rms,
                           reference_rms_error=ref_rms, tip_rms_error_reference=tip_ref_rms,
                           judged_from=k0 * h,
                           peak_tension=tuple(float(x) for x in np.max(result.tension, axis=0)) if result.tension.size else (),
                           tip_reach=reach)
