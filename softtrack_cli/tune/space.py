"""The design's free choices and how the search walks them (pure: no I/O, no solver).

A candidate is an observer choice (``α_o``, the disturbance order ``q_d``, the gain bound
``κ``) and a controller choice (``α_c``, the gain bound ``κ_c``, the effort penalty ``ρ_u``,
the condition bound ``x̄``; for the paper's decoupled law also the reference-model pole
factor). The two LMIs are separable: (29) does not see the controller and (33'') does not see
the observer (method.md §5, §6b), so ``n_o`` observers and ``n_c`` controllers cost ``n_o + n_c``
LMI solves and give ``n_o · n_c`` loops, each checked in milliseconds to a second.

The walk:

1. **Coarse grid**: every ``α_o`` of :data:`OBSERVER_DECAY_RATES` with every ``α_c`` of
   :data:`CONTROLLER_DECAY_RATES`, the other choices at their base values (the config's, that
   is the defaults when the design is free).
2. **Refinement** (successive halving, ``rounds`` times): around each incumbent (the
   :data:`INCUMBENTS` places: the fastest certified candidate on the robot and the fastest on
   every model, or the one nearest to certification), the decay rates one half-step either side (the step halves every round), and
   each secondary choice moved one notch of its list (:data:`OBSERVER_GAIN_BOUNDS`,
   :data:`DISTURBANCE_ORDERS`, ...), one at a time.

The order is not searched: it changes the design model, and every order needs its own ``bound``
(η and c from 64 full-order trajectories, 8–10 s on the trunk), more than the whole search of
the gains at one order. ``reduce``'s order criterion picks it (the lightly damped modes up to
1.5 × Nyquist, method.md §3).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

#: Coarse grid of α_o: from the authors' toolbox value 0.15 (ρ(A_o − K_oC_o) < 0.92) to 0.75
#: (ρ < 0.5, an observer error gone in 3 periods); beyond it (29) asks the observer to outrun
#: the fastest modes the design model keeps (14 Hz on the trunk at 25 Hz sampling).
OBSERVER_DECAY_RATES = (0.15, 0.3, 0.45, 0.6, 0.75)
#: Coarse grid of α_c: from the default 0.05 (ρ < 0.975) to 0.6 (ρ < 0.63). Measured on the
#: trunk: α_c = 0.6 with α_o = 0.7 recovers a 10 mm push in 0.44 s on the nominal model and is
#: unstable on the twice-refined mesh (ρ 1.045): the grid spans the robust and the fragile end.
CONTROLLER_DECAY_RATES = (0.05, 0.15, 0.3, 0.45, 0.6)
#: Disturbance orders tried around the incumbent (0: the PI observer; 1 also estimates a
#: ramp of the actuator-channel disturbance, at m more observer states).
DISTURBANCE_ORDERS = (0, 1)
#: Observer gain bounds κ tried around the incumbent (the toolbox's 10, a third, three times).
OBSERVER_GAIN_BOUNDS = (3.0, 10.0, 30.0)
#: Controller gain bounds κ_c tried around the incumbent (the default 100, a third, three
#: times): the bound limits how hard the feedback acts on what the model gets wrong.
CONTROLLER_GAIN_BOUNDS = (30.0, 100.0, 300.0)
#: Effort penalties ρ_u tried around the incumbent (none; rows ρ_u Y beside the tracking rows).
EFFORT_PENALTIES = (0.0, 0.1, 1.0)
#: Condition bounds x̄ of X_t tried around the incumbent (lmi/controller.py: the optimum sits
#: on the bound, so x̄ is a design choice: 1e3 to 1e5 around the default 1e4).
CONDITION_BOUNDS = (1e3, 1e4, 1e5)
#: Reference-model pole factors tried around the incumbent (the decoupled law only: the lag
#: chains' poles at this × the reduced model's real parts; the toolbox's 1.5, then faster).
REFERENCE_POLE_FACTORS = (1.5, 3.0, 6.0)
#: Refinement rounds after the coarse grid: each halves the decay-rate step, so two rounds
#: place the decay rates to a quarter of the coarse spacing (0.0375).
REFINEMENT_ROUNDS = 2
#: Places refined per round: the fastest certified candidate on the robot and the fastest on
#: every model (pareto.py). On the trunk the fastest of the coarse grid on the robot sat at
#: α_o = 0.75 (0.44 s, 2.08 s on the refined mesh), while refining the fastest on every model
#: (α_o = 0.15) found α_o = 0.1125, α_c = 0.425, κ_c = 300: 0.32 s on the robot, 0.92 s on the
#: refined mesh. One place misses the other region.
INCUMBENTS = 2
#: Decay rates stay inside (DECAY_RATE_FLOOR, DECAY_RATE_CEILING) during refinement: α → 0
#: is a loop on the unit circle, α → 1 a deadbeat one that no gain bound allows.
#: The tip's RMS error to the wanted trajectories, % of their size, worst over the models of the
#: robot, within which a candidate is preferred: the feedforward is the design model's, so on a
#: finer mesh or another material the feedback makes up the difference. On the P2 trunk the
#: fastest push on the robot (0.40 s, α_c 0.15) left the 0.5 Hz sine 6.9 % off on the finer mesh;
#: α_c 0.4 keeps every model within 4.3 % for a push of 0.48 s.
TRACKING_LIMIT = 5.0

#: The largest full-order spectral radius over the models of the robot within which a candidate
#: is preferred: a margin to the unit circle for what no model holds. On the P2 trunk with the
#: bent trunk among its models the fastest push (0.64 s) is reached at ρ 0.981 (α_o 0.0375) and
#: at ρ 0.963 (α_o 0.075).
RADIUS_LIMIT = 0.97

DECAY_RATE_FLOOR = 0.01
DECAY_RATE_CEILING = 0.95

#: The config keys the search sets, per section: a config that gives none of them leaves the
#: design free (and ``run`` searches it).
OBSERVER_KEYS = ("decay_rate", "disturbance_order", "gain_bound")
CONTROLLER_KEYS = ("decay_rate", "gain_bound", "effort_penalty", "condition_bound", "reference_pole_factor")


@dataclass(frozen=True, order=True)
class ObserverChoice:
    """The observer's free choices (config section ``observer``)."""

    decay_rate: float
    disturbance_order: int
    gain_bound: float

    def keys(self) -> dict:
        """As config keys of the ``observer`` section."""
        return {"decay_rate": float(self.decay_rate), "disturbance_order": int(self.disturbance_order),
                "gain_bound": float(self.gain_bound)}

    def label(self) -> str:
        """Short text for tables."""
        return f"α_o {self.decay_rate:.4g}, q_d {self.disturbance_order}, κ {self.gain_bound:.3g}"


@dataclass(frozen=True, order=True)
class ControllerChoice:
    """The controller's free choices (config section ``controller``); ``reference_pole_factor``
    is None for the laws without a lag-chain reference model."""

    decay_rate: float
    gain_bound: float
    effort_penalty: float
    condition_bound: float
    reference_pole_factor: float | None = None

    def keys(self) -> dict:
        """As config keys of the ``controller`` section (the pole factor only when it applies)."""
        out = {"decay_rate": float(self.decay_rate), "gain_bound": float(self.gain_bound),
               "effort_penalty": float(self.effort_penalty), "condition_bound": float(self.condition_bound)}
        if self.reference_pole_factor is not None:
            out["reference_pole_factor"] = float(self.reference_pole_factor)
        return out

    def label(self) -> str:
        """Short text for tables."""
        text = (f"α_c {self.decay_rate:.4g}, κ_c {self.gain_bound:.3g}, ρ_u {self.effort_penalty:.3g}, "
                f"x̄ {self.condition_bound:.3g}")
        return text + ("" if self.reference_pole_factor is None else f", pole ×{self.reference_pole_factor:.3g}")


@dataclass(frozen=True)
class SearchSpace:
    """The grids and lists of the search (module docstring), and the base choices.

    Attributes
    ----------
    observer_decay_rates, controller_decay_rates : tuple of float
        The coarse grid.
    disturbance_orders, observer_gain_bounds, controller_gain_bounds, effort_penalties,
    condition_bounds : tuple
        The notches of the secondary choices.
    reference_pole_factors : tuple of float or None
        None: the law has no lag-chain reference model.
    base_observer, base_controller : ObserverChoice, ControllerChoice
        The secondary choices of the coarse grid.
    rounds : int
        Refinement rounds.
    fastest_on : {"robot", "every-model"}
        What the incumbent and the answer are fastest on (softtrack_cli/tune/pareto.py).
    incumbents : int
        Places refined per round (:data:`INCUMBENTS`).
    tracking_limit : float or None
        Tip RMS error to the wanted trajectories (% of their size, worst over the models) a
        candidate must keep to be preferred (:data:`TRACKING_LIMIT`); None: no limit.
    radius_limit : float or None
        Largest full-order spectral radius over the models a candidate must keep to be
        preferred (:data:`RADIUS_LIMIT`); None: no limit.
    """

    observer_decay_rates: tuple[float, ...]
    controller_decay_rates: tuple[float, ...]
    disturbance_orders: tuple[int, ...]
    observer_gain_bounds: tuple[float, ...]
    controller_gain_bounds: tuple[float, ...]
    effort_penalties: tuple[float, ...]
    condition_bounds: tuple[float, ...]
    reference_pole_factors: tuple[float, ...] | None
    base_observer: ObserverChoice
    base_controller: ControllerChoice
    rounds: int = REFINEMENT_ROUNDS
    fastest_on: str = "robot"
    incumbents: int = INCUMBENTS
    tracking_limit: float | None = TRACKING_LIMIT
    radius_limit: float | None = RADIUS_LIMIT

    def coarse(self) -> tuple[list[ObserverChoice], list[ControllerChoice]]:
        """The coarse grid's observers and controllers (every pair is a candidate)."""
        obs = [replace(self.base_observer, decay_rate=float(a)) for a in self.observer_decay_rates]
        ctl = [replace(self.base_controller, decay_rate=float(a)) for a in self.controller_decay_rates]
        return sorted(set(obs)), sorted(set(ctl))

    def step(self, rates: tuple[float, ...], round_: int) -> float:
        """The decay-rate half-step of refinement round ``round_`` (1, 2, ...)."""
        values = sorted(set(rates))
        spacing = min((b - a for a, b in zip(values, values[1:])), default=0.1)
        return spacing / 2 ** round_

    def neighbours(self, observer: ObserverChoice, controller: ControllerChoice, round_: int
                   ) -> tuple[list[ObserverChoice], list[ControllerChoice],
                              list[tuple[ObserverChoice, ControllerChoice]]]:
        """The candidates of refinement round ``round_`` around an incumbent.

        Returns
        -------
        observers, controllers : lists
            Every observer and controller the round's candidates use (the incumbent's too).
        pairs : list of (ObserverChoice, ControllerChoice)
            The decay rates' 3 × 3 neighbourhood, then each secondary choice moved one notch.
        """
        so = self.step(self.observer_decay_rates, round_)
        sc = self.step(self.controller_decay_rates, round_)
        obs_rates = [_clip(observer.decay_rate + d) for d in (-so, 0.0, so)]
        ctl_rates = [_clip(controller.decay_rate + d) for d in (-sc, 0.0, sc)]
        pairs = [(replace(observer, decay_rate=a), replace(controller, decay_rate=b))
                 for a in obs_rates for b in ctl_rates]
        for value in _notches(self.disturbance_orders, observer.disturbance_order):
            pairs.append((replace(observer, disturbance_order=int(value)), controller))
        for value in _notches(self.observer_gain_bounds, observer.gain_bound):
            pairs.append((replace(observer, gain_bound=float(value)), controller))
        for value in _notches(self.controller_gain_bounds, controller.gain_bound):
            pairs.append((observer, replace(controller, gain_bound=float(value))))
        for value in _notches(self.effort_penalties, controller.effort_penalty):
            pairs.append((observer, replace(controller, effort_penalty=float(value))))
        for value in _notches(self.condition_bounds, controller.condition_bound):
            pairs.append((observer, replace(controller, condition_bound=float(value))))
        if self.reference_pole_factors is not None and controller.reference_pole_factor is not None:
            for value in _notches(self.reference_pole_factors, controller.reference_pole_factor):
                pairs.append((observer, replace(controller, reference_pole_factor=float(value))))
        unique = list(dict.fromkeys(pairs))
        observers = sorted({o for o, _ in unique})
        controllers = sorted({c for _, c in unique})
        return observers, controllers, unique


def _clip(rate: float) -> float:
    """A decay rate kept inside the refinement's range, rounded to 6 decimals so that the same
    point reached by two paths is one candidate (and writes as a short config value)."""
    return round(min(max(rate, DECAY_RATE_FLOOR), DECAY_RATE_CEILING), 6)


def _notches(values: tuple, current) -> list:
    """The neighbours of ``current`` in the sorted list ``values`` (or the nearest entries
    when ``current`` is not in it)."""
    ordered = sorted(set(values))
    if not ordered:
        return []
    if current in ordered:
        i = ordered.index(current)
        return [ordered[j] for j in (i - 1, i + 1) if 0 <= j < len(ordered)]
    below = [v for v in ordered if v < current]
    above = [v for v in ordered if v > current]
    return ([below[-1]] if below else []) + ([above[0]] if above else [])


def design_is_free(observer_fields_set, controller_fields_set) -> bool:
    """Whether a config leaves the design to the search: it sets none of
    :data:`OBSERVER_KEYS` in ``observer`` and none of :data:`CONTROLLER_KEYS` in ``controller``."""
    return not (set(OBSERVER_KEYS) & set(observer_fields_set)) and not (
        set(CONTROLLER_KEYS) & set(controller_fields_set))
