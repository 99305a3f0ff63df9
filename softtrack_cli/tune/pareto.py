"""Scores, the Pareto front and the choice of the design search (pure).

Every designed candidate gets the objective vector (all minimised; see :data:`OBJECTIVES`):

1. ``push``: push recovery on the robot's plant (to 2 % of the push's peak deviation), s;
2. ``push_models``: the same, the worst over the other models of the robot, s;
3. ``settling``: point-to-point settling, the worst over the robot and the other models, s (on
   the robot itself the feedforward makes it the shaped move's time for any stable design, so
   what differs is how the feedback handles what another model does differently);
4. ``tracking``: the tip's RMS error to the wanted trajectories (the scenarios without a push),
   the worst over scenarios and models, % of each scenario's size;
5. ``effort``: the largest ``|u|`` on the robot, N;
6. ``saturation``: the largest fraction of the time a cable sits at a tension limit (robot);
7. ``manifold``: the manifold (41') over the workspace level c;
8. ``radius``: the full-order spectral radius, the largest over the robot and the other models.

A model on which the loop is unstable scores ``inf`` in what it would have measured; a figure
the config has no scenario for scores 0 for everyone (it decides nothing).

**The fastest certified design** (what the search writes), among the certified candidates
(stable on every model, (35) proved, manifold inside c), ``fastest_on``:

- ``"robot"`` (the default): first the candidates that recover the push and settle on every
  model within their scenarios (a loop stable at ρ = 0.994 on a finer mesh is certified, but it
  holds nothing there); among them first those that keep the largest spectral radius over
  the models within the ``radius_limit`` (a margin to the unit circle), then among those the
  ones that keep the tip within the ``tracking_limit`` RMS of the wanted trajectories on every
  model (the feedforward is computed from the design model: on another model the feedback
  must make up the difference); among them the smallest push recovery on the robot's plant; then the
  smallest worst settling; then the smallest worst push recovery on the other models; then the
  smallest largest spectral radius;
- ``"every-model"``: the candidates within the ``radius_limit``, then within the
  ``tracking_limit``, first; then the smallest
  push recovery worst over all models; then the smallest worst
  settling; then the smallest largest spectral radius; then the robot's push recovery.

Without a push scenario the settling comes first. The last tie-break is the candidate's choices
in their natural order, so that the choice never depends on the evaluation order.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

from .evaluate import Evaluation

#: Names of the objective vector's entries, in order (module docstring).
OBJECTIVES = ("push", "push_models", "settling", "tracking", "effort", "saturation", "manifold", "radius")
#: What "fastest" is judged on (module docstring).
FASTEST_ON = ("robot", "every-model")


def _worst(values: Iterable[float | None]) -> float:
    vals = [v for v in values if v is not None]
    return max(vals) if vals else 0.0


def objectives(ev: Evaluation, models: Sequence[str]) -> tuple[float, ...]:
    """The objective vector of a designed candidate (module docstring).

    Parameters
    ----------
    ev : Evaluation
    models : sequence of str
        Every model's name (``"robot"`` first): a model missing from ``ev.scores`` (the loop is
        unstable there) scores ``inf``.
    """
    robot = ev.scores.get("robot")
    if robot is None:
        return (math.inf,) * len(OBJECTIVES)
    has_push = robot.push_recovery is not None
    has_settle = robot.settling is not None
    has_rms = robot.rms_percent is not None
    push, settle, rms = [], [], []
    for name in models:
        s = ev.scores.get(name)
        if name != "robot":
            push.append((math.inf if s is None else s.push_recovery) if has_push else None)
        settle.append((math.inf if s is None else s.settling) if has_settle else None)
        rms.append((math.inf if s is None else s.rms_percent) if has_rms else None)
    return (
        float(robot.push_recovery) if has_push else 0.0,
        _worst(push),
        _worst(settle),
        _worst(rms),
        float(robot.max_abs_u),
        float(robot.saturation),
        float(ev.manifold_ratio),
        float(ev.max_radius),
    )


def dominates(a: Sequence[float], b: Sequence[float]) -> bool:
    """``a`` is no worse than ``b`` in every objective and better in one."""
    return all(x <= y for x, y in zip(a, b)) and any(x < y for x, y in zip(a, b))


def pareto_front(evaluations: Sequence[Evaluation], models: Sequence[str]) -> list[int]:
    """Indices (into ``evaluations``, ascending) of the designed candidates that no other
    designed candidate dominates. Candidates without a loop on the robot are left out."""
    pts = [(i, objectives(ev, models)) for i, ev in enumerate(evaluations)
           if ev.error is None and "robot" in ev.scores]
    front = []
    for i, a in pts:
        if not any(dominates(b, a) for j, b in pts if j != i):
            front.append(i)
    return front


def fastest_key(ev: Evaluation, models: Sequence[str], on: str = "robot",
                tracking_limit: float | None = None, radius_limit: float | None = None) -> tuple:
    """The order in which certified candidates are preferred (module docstring).

    Parameters
    ----------
    tracking_limit : float, optional
        Tip RMS error to the wanted trajectories, % of their size, worst over the models, that
        a candidate must keep to come first; None: no limit.
    radius_limit : float, optional
        Largest full-order spectral radius over the models a candidate must keep to come
        first; None: no limit.
    """
    push, push_models, settling, tracking, *_, radius = objectives(ev, models)
    margin = radius_limit is None or radius <= radius_limit
    tracks = tracking_limit is None or tracking <= tracking_limit
    if on == "robot":
        holds = math.isfinite(push_models) and math.isfinite(settling)
        return (not holds, not margin, not tracks, push, settling, push_models, radius, ev.key)
    if on == "every-model":
        return (not margin, not tracks, max(push, push_models), settling, radius, push, ev.key)
    raise ValueError(f"fastest_on must be one of {FASTEST_ON}, got {on!r}")


def choose(evaluations: Sequence[Evaluation], models: Sequence[str], on: str = "robot",
           tracking_limit: float | None = None, radius_limit: float | None = None) -> Evaluation | None:
    """The fastest certified candidate, or None when none is certified."""
    certified = [ev for ev in evaluations if ev.certified]
    if not certified:
        return None
    return min(certified, key=lambda ev: fastest_key(ev, models, on, tracking_limit, radius_limit))


def shortfall(ev: Evaluation) -> float:
    """How far a candidate is from being certified (0 when it is): the largest of
    ``ρ_max − 1`` and ``manifold / c − 1``; ``inf`` without a loop."""
    if ev.error is not None or not ev.radii:
        return math.inf
    gaps = [ev.max_radius - 1.0]
    if ev.stable_everywhere:
        gaps.append(ev.manifold_ratio - 1.0)
    return max(0.0, *gaps)


def incumbent(evaluations: Sequence[Evaluation], models: Sequence[str], on: str = "robot",
              tracking_limit: float | None = None, radius_limit: float | None = None) -> Evaluation | None:
    """Where the refinement looks next: the fastest certified candidate, else the one nearest
    to certification (:func:`shortfall`, then the faster)."""
    best = choose(evaluations, models, on, tracking_limit, radius_limit)
    if best is not None:
        return best
    designed = [ev for ev in evaluations if ev.error is None and ev.radii]
    if not designed:
        return None
    return min(designed, key=lambda ev: (shortfall(ev), fastest_key(ev, models, on, tracking_limit, radius_limit)))



def incumbents(evaluations: Sequence[Evaluation], models: Sequence[str], on: str = "robot", *,
               count: int = 2, tracking_limit: float | None = None,
               radius_limit: float | None = None) -> list[Evaluation]:
    """Up to ``count`` places for the refinement: the fastest certified candidate by ``on``, the
    fastest by the other criterion of :data:`FASTEST_ON` (the fastest on the robot and the fastest
    on every model lie at the two ends of the front's speed), then the next fastest by ``on``;
    without a certified candidate the nearest one (:func:`incumbent`)."""
    certified = [ev for ev in evaluations if ev.certified]
    if not certified:
        best = incumbent(evaluations, models, on, tracking_limit, radius_limit)
        return [] if best is None else [best]
    other = next(o for o in FASTEST_ON if o != on)
    by_on = sorted(certified, key=lambda ev: fastest_key(ev, models, on, tracking_limit, radius_limit))
    order = [by_on[0], min(certified, key=lambda ev: fastest_key(ev, models, other, tracking_limit, radius_limit))]
    order += by_on[1:]
    taken: list[Evaluation] = []
    for ev in order:
        if all(ev.key != t.key for t in taken):
            taken.append(ev)
        if len(taken) == count:
            break
    return taken
