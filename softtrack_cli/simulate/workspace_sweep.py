"""The workspace sweep: how far the certified loop holds along directions (method.md §10).

Two pure parts of bench/bench_workspace.py:

- :func:`static_reach`: the largest ``r`` for which some input ``u`` in the tension box
  holds the static output ``G u`` at ``r e`` on every constrained row (a linear program).
  With ``e`` the tip direction and the other tip rows at 0, it is the linear static workspace
  along that direction *with the tip in the plane* (the loop tracks every tip row, so a target
  in the tip's x–y plane keeps ``tip.z`` at 0); rows left free (the internal cable
  combinations the shaping may use) do not constrain it. It differs from
  :func:`~softtrack_cli.simulate.scenarios.linear_reach`, the largest projection ``dᵀ G_tip u``,
  which lets the other tip rows go where they like.
- :func:`bisect_reach`: bisection of a pass/fail test on the reach.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..errors import InputError, NumericalError


def plane_directions(count: int) -> np.ndarray:
    """``count`` unit directions in the x–y plane at ``0, 360/count, …`` degrees, (count, 3)."""
    if isinstance(count, bool) or int(count) != count or count < 1:
        raise InputError(f"the number of directions must be a positive integer, got {count!r}")
    angle = 2.0 * np.pi * np.arange(int(count)) / int(count)
    return np.column_stack([np.cos(angle), np.sin(angle), np.zeros(angle.size)])


def static_reach(G: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, e: np.ndarray,
                 free: Sequence[int] = ()) -> float:
    """Largest static output along ``e`` within the tension box, by linear programming.

    ``max r`` over ``(u, r)`` subject to ``(G u)_i = r e_i`` for every row ``i`` not in
    ``free``, ``u_min ≤ u ≤ u_max``, ``r ≥ 0`` (HiGHS, scipy ``linprog``). ``u = 0`` (the
    pretension, inside the box) with ``r = 0`` is always feasible, and the box bounds ``r``
    unless ``G`` moves nothing along ``e``.

    Parameters
    ----------
    G : (p, m) float, m/N
        Static gain from the cable inputs ``λ − λ0`` to the outputs.
    u_min, u_max : (m,) float, N
        The box of the inputs (``λ_min − λ0``, ``λ_max − λ0``), ``u_min ≤ 0 ≤ u_max``.
    e : (p,) float
        The output direction (the tip's unit direction on its rows, 0 on the rows held at 0).
    free : sequence of int
        Rows left unconstrained.

    Returns
    -------
    float
        ``r``, in the units of ``G u`` (m).

    Raises
    ------
    InputError
        Inconsistent shapes, a box that does not contain 0, ``e`` zero on the constrained rows.
    NumericalError
        The linear program did not solve.
    """
    from scipy.optimize import linprog

    G = np.asarray(G, float)
    if G.ndim != 2:
        raise InputError(f"static gain must be a (p, m) matrix, got shape {G.shape}")
    p, m = G.shape
    lo = np.asarray(u_min, float).reshape(-1)
    hi = np.asarray(u_max, float).reshape(-1)
    e = np.asarray(e, float).reshape(-1)
    if lo.size != m or hi.size != m or e.size != p:
        raise InputError(f"static reach: the gain is {p}×{m}, the box has {lo.size} and {hi.size} "
                         f"bounds, the direction {e.size} rows")
    if np.any(lo > 0) or np.any(hi < 0):
        raise InputError("static reach: the input box must contain 0 (the pretension)")
    rows = [i for i in range(p) if i not in set(int(j) for j in free)]
    if not rows or not np.any(e[rows]):
        raise InputError("static reach: the direction is zero on every constrained row")
    A = np.hstack([G[rows], -e[rows, None]])
    c = np.zeros(m + 1)
    c[-1] = -1.0
    res = linprog(c, A_eq=A, b_eq=np.zeros(len(rows)), bounds=list(zip(lo, hi)) + [(0.0, None)],
                  method="highs")
    if res.status == 3:
        raise InputError("static reach: unbounded: the gain moves nothing along the direction")
    if not res.success:
        raise NumericalError(f"static reach: the linear program failed: {res.message}")
    return float(res.x[-1])


@dataclass(frozen=True)
class Trial:
    """One test of a reach.

    Attributes
    ----------
    reach : float, m
    passed : bool
    reason : str or None
        Why it failed (the test's words), None when it passed.
    error : float or None, m
        The measured error (None when nothing was run).
    """

    reach: float
    passed: bool
    reason: str | None = None
    error: float | None = None


@dataclass(frozen=True)
class ReachSearch:
    """The result of :func:`bisect_reach`.

    Attributes
    ----------
    reach : float or None, m
        The largest reach that passed; None when none did (not even ``lo``).
    failed : float, m
        The smallest reach known to fail (``hi`` when no tested one failed).
    reason : str
        Why ``failed`` fails (``hi_reason`` when it is ``hi``).
    trials : tuple of Trial
        In the order they were run.
    """

    reach: float | None
    failed: float
    reason: str
    trials: tuple[Trial, ...]


def bisect_reach(test: Callable[[float], Trial], lo: float, hi: float, steps: int, *,
                 hi_reason: str) -> ReachSearch:
    """Bisection of the reach between ``lo`` (expected to pass) and ``hi`` (known to fail).

    ``steps`` midpoints are tested, each halving the bracket ``[passed, failed]``, so that
    after them ``failed − passed = (hi − lo) / 2^steps``. ``hi`` itself is not tested (the
    caller knows why it fails: ``hi_reason``); ``lo`` is tested only when no midpoint passed,
    to say whether anything passes. The test is assumed monotone (a reach passes when a
    larger one does).

    Parameters
    ----------
    test : callable(reach) -> Trial
    lo, hi : float, m
        ``0 < lo < hi``.
    steps : int ≥ 1
    hi_reason : str

    Returns
    -------
    ReachSearch
    """
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise InputError(f"reach bracket must satisfy 0 < lo < hi, got [{lo}, {hi}]")
    if isinstance(steps, bool) or int(steps) != steps or steps < 1:
        raise InputError(f"bisection steps must be a positive integer, got {steps!r}")
    passed, failed, reason = float(lo), float(hi), hi_reason
    trials: list[Trial] = []
    any_passed = False
    for _ in range(int(steps)):
        mid = 0.5 * (passed + failed)
        trial = test(mid)
        trials.append(trial)
        if trial.passed:
            passed, any_passed = mid, True
        else:
            failed, reason = mid, str(trial.reason)
    if not any_passed:
        trial = test(float(lo))
        trials.append(trial)
        if not trial.passed:
            return ReachSearch(None, float(lo), str(trial.reason), tuple(trials))
    return ReachSearch(passed, failed, reason, tuple(trials))
