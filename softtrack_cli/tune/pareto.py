"""Scores, the Pareto front and the choice of the design search (pure).

Every designed candidate gets the objective vector (all minimised; see :data:`OBJECTIVES`):

1. ``push``: push recovery, the worst over the robot's plant and the other models, s;
2. ``settling``: point-to-point settling, the worst over the models, s;
3. ``tracking``: the tip's RMS error to the wanted trajectories (the scenarios without a push),
   the worst over scenarios and models, % of each scenario's size;
4. ``effort``: the largest ``|u|`` on the robot, N;
5. ``saturation``: the largest fraction of the time a cable sits at a tension limit (robot);
6. ``manifold``: the manifold (41') over the workspace level c;
7. ``radius``: the full-order spectral radius, the largest over the robot and the other models.

A model on which the loop is unstable scores ``inf`` in what it would have measured; a figure
the config has no scenario for scores 0 for everyone (it decides nothing).

Worst over the models, because what the search must find is feedback that is fast on every
model of the robot: a loop stable on a finer mesh at ρ = 0.994 is certified, but it does not
recover a push there within the scenario, and it scores ``inf``.

**The fastest certified design** (what the search writes): among the certified candidates,
the smallest worst push recovery; then the smallest worst settling; then the smallest largest
spectral radius (the most robust of equally fast designs); then the push recovery on the
robot's plant alone; then the candidate's choices in their natural order (so that the choice
never depends on evaluation order).
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

from .evaluate import Evaluation

#: Names of the objective vector's entries, in order (module docstring).
OBJECTIVES = ("push", "settling", "tracking", "effort", "saturation", "manifold", "radius")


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
        push.append((math.inf if s is None else s.push_recovery) if has_push else None)
        settle.append((math.inf if s is None else s.settling) if has_settle else None)
        rms.append((math.inf if s is None else s.rms_percent) if has_rms else None)
    return (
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


def fastest_key(ev: Evaluation, models: Sequence[str]) -> tuple:
    """The order in which certified candidates are preferred (module docstring)."""
    obj = objectives(ev, models)
    scores = ev.scores.get("robot")
    robot = None if scores is None else scores.push_recovery
    return (obj[0], obj[1], obj[6], math.inf if robot is None else robot, ev.key)


def choose(evaluations: Sequence[Evaluation], models: Sequence[str]) -> Evaluation | None:
    """The fastest certified candidate, or None when none is certified."""
    certified = [ev for ev in evaluations if ev.certified]
    return min(certified, key=lambda ev: fastest_key(ev, models)) if certified else None


def shortfall(ev: Evaluation) -> float:
    """How far a candidate is from being certified (0 when it is): the largest of
    ``ρ_max − 1`` and ``manifold / c − 1``; ``inf`` without a loop."""
    if ev.error is not None or not ev.radii:
        return math.inf
    gaps = [ev.max_radius - 1.0]
    if ev.stable_everywhere:
        gaps.append(ev.manifold_ratio - 1.0)
    return max(0.0, *gaps)


def incumbent(evaluations: Sequence[Evaluation], models: Sequence[str]) -> Evaluation | None:
    """Where the refinement looks next: the fastest certified candidate, else the one nearest
    to certification (:func:`shortfall`, then the faster)."""
    best = choose(evaluations, models)
    if best is not None:
        return best
    designed = [ev for ev in evaluations if ev.error is None and ev.radii]
    if not designed:
        return None
    return min(designed, key=lambda ev: (shortfall(ev), fastest_key(ev, models)))
