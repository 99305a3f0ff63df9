"""Why nothing certified, and what would relax it (pure).

A candidate is certified when both LMIs exist, the full-order loop is stable on the robot and
on every other model, and (35) is proved with the manifold (41') inside the workspace level c.
When no candidate gets there, :func:`explain` reports, for each condition that stopped the
search, the candidate that came nearest and the keys that would relax it.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from .search import SearchResult


@dataclass(frozen=True)
class Reason:
    """One condition that no candidate met.

    Attributes
    ----------
    condition : str
        ``"reduced model"``, ``"detectability"``, ``"observer LMI"``, ``"controller LMI"``,
        ``"spectral radius"``, ``"manifold"`` or ``"certificate"``.
    nearest : str
        The closest any candidate came, with the candidate.
    relax : str
        What would relax it (config keys).
    value : float
        The nearest figure (ρ, manifold / c, or the number of candidates it stopped).
    """

    condition: str
    nearest: str
    relax: str
    value: float

    def text(self) -> str:
        """One line for the terminal."""
        return f"{self.condition}: {self.nearest}; {self.relax}"


def _most_common(messages: list[str]) -> str:
    return Counter(messages).most_common(1)[0][0]


def explain(result: SearchResult, *, reduced_radius: float, eta: float, workspace_level: float,
            x_star_bound: float | None, order: int, cables: int, measured: int) -> list[Reason]:
    """The reasons, most fundamental first (module docstring).

    Parameters
    ----------
    result : SearchResult
    reduced_radius : float
        ``ρ(A_r)`` of the design model.
    eta, workspace_level : float
        η and c of stage ``bound``.
    x_star_bound : float or None
        X̄* of the covered references (model-following law).
    order, cables, measured : int
        r, m and the measured rows p_m.
    """
    reasons: list[Reason] = []
    evs = result.evaluations
    if not reduced_radius < 1.0:
        reasons.append(Reason(
            "reduced model", f"the design model at r = {order} is unstable (ρ(A_r) = {reduced_radius:.4g})",
            "try another order (reduce.order, reduce.candidate_orders) or method (reduce.method)", reduced_radius))
    obs = [d for k, d in result.designs.items() if type(k).__name__ == "ObserverChoice"]
    ctl = [d for k, d in result.designs.items() if type(k).__name__ == "ControllerChoice"]
    obs_fail = [d.error for d in obs if d.error]
    ctl_fail = [d.error for d in ctl if d.error]
    if obs and len(obs_fail) == len(obs):
        msg = _most_common(obs_fail)
        if "detectab" in msg.lower():
            reasons.append(Reason(
                "detectability", msg,
                f"measure more outputs: at least one per cable ({cables}; now {measured}) whose DC gain has full "
                "column rank (assemble.measured, e.g. the cable displacements), or another order (reduce.order)",
                float(len(obs_fail))))
        else:
            reasons.append(Reason(
                "observer LMI", f"(29) failed for every one of {len(obs)} observers; most often: {msg}",
                "lower decay rates (tune.observer_decay_rates), larger gain bounds (tune.observer_gain_bounds), "
                "or another order (reduce.order)", float(len(obs_fail))))
    if ctl and len(ctl_fail) == len(ctl):
        msg = _most_common(ctl_fail)
        relax = ("square tracking: as many tracked rows as cables (assemble.tracked)" if "integral" in msg.lower()
                 else "lower decay rates (tune.controller_decay_rates), larger gain or condition bounds "
                      "(tune.controller_gain_bounds, tune.condition_bounds), or another order (reduce.order)")
        reasons.append(Reason("controller LMI", f"(33'') failed for every one of {len(ctl)} controllers; most "
                              f"often: {msg}", relax, float(len(ctl_fail))))
    designed = [ev for ev in evs if ev.error is None and ev.radii]
    if designed and not any(ev.stable_everywhere for ev in designed):
        best = min(designed, key=lambda ev: (ev.max_radius, ev.key))
        worst_model = max(best.radii, key=lambda n: best.radii[n])
        where = "the robot's plant" if worst_model == "robot" else f"the other model {worst_model!r}"
        reasons.append(Reason(
            "spectral radius",
            f"every loop is unstable on some model; nearest ρ = {best.max_radius:.4f} on {where} "
            f"({best.observer.label()}; {best.controller.label()})",
            "slower decay rates (tune.observer_decay_rates, tune.controller_decay_rates), smaller gain bounds, or a "
            "design model closer to the robot (a higher order, reduce.order; a converged mesh as the design model)",
            best.max_radius))
    stable = [ev for ev in designed if ev.stable_everywhere]
    proved = [ev for ev in stable if ev.proved]
    if stable and not proved:
        best = stable[0]
        reasons.append(Reason(
            "certificate", f"(35) not proved for any of {len(stable)} loops stable on every model; e.g. "
            f"{best.observer.label()}; {best.controller.label()}: {best.iss_reason}",
            "slower decay rates, or certify.alpha_tol / certify.solver", float(len(stable))))
    if proved and not any(ev.certified for ev in proved):
        best = min(proved, key=lambda ev: (ev.manifold_ratio, ev.key))
        ref = ""
        if x_star_bound is not None and workspace_level > 0:
            share = x_star_bound ** 2 / workspace_level
            ref = (f"; the references alone take ‖x_r*‖² ≤ {x_star_bound ** 2:.3g} = {100 * share:.3g} % of c"
                   + (" (they fill the workspace: shrink or slow the scenarios, simulate)" if share >= 1 else ""))
        reasons.append(Reason(
            "manifold",
            f"nearest manifold (41') {100 * best.manifold_ratio:.3g} % of c = {workspace_level:.4g} "
            f"({best.observer.label()}; {best.controller.label()}){ref}",
            f"a larger workspace level c (a wider tension range, assemble.actuation; bound.level_margin), smaller "
            f"scenarios (simulate), or a smaller η = {eta:.3g} (a higher order, reduce.order; more sensors)",
            best.manifold_ratio))
    if not reasons and not evs:
        reasons.append(Reason("search", "no candidate was evaluated", "check the tune section's grids", math.nan))
    return reasons
