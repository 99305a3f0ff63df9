"""One candidate of the design search: designed, certified, checked and scored (pure numerics).

Everything a worker needs is one picklable :class:`Problem` (the design model, η and c, the
robot's exact sampled plant and the other models', the shaped scenarios); the three task
functions are plain functions of it, so that they run the same in this process or on any Dask
worker, and give the same numbers there (BLAS on one thread, the solvers deterministic).

A candidate is checked cheapest first (method.md §6b, §7):

1. the two LMIs, (29) and (33''), each re-proved in float64 (:mod:`softtrack_cli.lmi.scaling`);
2. the full-order loop's spectral radius on the robot's exact zero-order-hold plant and on every
   other model (every eigenvalue of a small dense matrix, about a millisecond each);
3. the scenarios on the robot's plant, and on each other model where the loop is stable there;
4. the ISS certificate (35) with the manifold (41') against c, only when the loop is stable on
   every model (a candidate unstable on one model is not certified, whatever (35) says).

Every failure (an infeasible LMI, a solver breakdown, an undetectable model) is recorded as the
candidate's reason, never raised: a search meets every such corner.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .space import ControllerChoice, ObserverChoice


@dataclass(frozen=True)
class Problem:
    """What every candidate is designed on and judged by.

    Attributes
    ----------
    reduced : ReducedModel
        The design model (its projection bases dropped: the designs do not use them).
    eta : float
        η of stage ``bound``.
    workspace_level : float
        c of stage ``bound``.
    limits : ActuatorLimits
    robot : ModalPlant
        The robot's exact sampled plant (with the push load's columns).
    others : tuple of (str, ModalPlant)
        Other models of the robot, same cables and outputs.
    scenarios : tuple of Scenario
        The scenarios the certificate covers (within the tension limits).
    s_stars : tuple of (T, m_s) float or None
        Their shaped reference inputs, when they do not depend on the candidate (the
        model-following law: the reference model is the design model); None: computed per
        candidate from its reference model.
    shaping : bool
        The decoupled law's ``simulate.shaping.enabled``.
    s_bar : float or None
        ``certify.s_bar`` when the config fixes it; None: from the shaped references.
    x_star_bound : float or None
        X̄* of the model-following certificate (41').
    tracked_names : tuple of str
    marker : str
    observer_options, controller_options, certify_options, loop_options : dict
        The config's fixed (not searched) keys, as the stages pass them.
    """

    reduced: Any
    eta: float
    workspace_level: float
    limits: Any
    robot: Any
    others: tuple
    scenarios: tuple
    s_stars: tuple | None
    shaping: bool
    s_bar: float | None
    x_star_bound: float | None
    tracked_names: tuple
    marker: str
    observer_options: dict
    controller_options: dict
    certify_options: dict
    loop_options: dict


@dataclass(frozen=True)
class ObserverGains:
    """A designed observer (what a :class:`~softtrack_cli.lmi.loop.LoopDesign` needs)."""

    A_o: np.ndarray
    B_o: np.ndarray
    C_o: np.ndarray
    K_o: np.ndarray
    q_d: int
    alpha_o: float
    gamma_o: float
    spectral_radius: float


@dataclass(frozen=True)
class ControllerGains:
    """A designed controller and its reference model."""

    A_s: np.ndarray
    B_s: np.ndarray
    C_s: np.ndarray
    kind: str
    L: np.ndarray
    L_star: np.ndarray
    L_i: np.ndarray
    feedforward: np.ndarray | None
    alpha_c: float
    spectral_radius: float


@dataclass(frozen=True)
class Designed:
    """The outcome of one LMI design: the gains, or why there are none."""

    choice: Any
    gains: Any
    error: str | None
    seconds: float
    #: CPU time of the task's thread, s (what the work costs, whatever else runs on the machine)
    cpu_seconds: float = 0.0


@dataclass(frozen=True)
class ModelScores:
    """The scenarios on one model (seconds, fractions; None where the config has no such
    scenario, ``inf`` where the run did not settle or recover).

    Attributes
    ----------
    push_recovery : float or None, s
        From the push's release until the tip stays within 2 % of the peak deviation.
    settling : float or None, s
        Of the point-to-point moves (2 % band), the largest over the tip axes.
    rms_percent : float or None
        The worst tip RMS error against the wanted trajectory over the scenarios without a push,
        % of the scenario's size.
    max_abs_u : float, N
    saturation : float
        The largest fraction of the samples a cable spends at a tension limit.
    """

    push_recovery: float | None = None
    settling: float | None = None
    rms_percent: float | None = None
    max_abs_u: float = math.inf
    saturation: float = 1.0


@dataclass(frozen=True)
class Evaluation:
    """One candidate, checked and scored (module docstring).

    Attributes
    ----------
    observer, controller : ObserverChoice, ControllerChoice
    error : str or None
        Why no loop exists (an LMI failed); None when both designs exist.
    rho_observer, rho_controller : float
        ``ρ(A_o − K_o C_o)`` and the error loop's ``ρ(A_e − B̄_e K_e)``.
    radii : dict name → float
        The full-order loop's spectral radius on the robot (``"robot"``) and each other model.
    proved : bool
        (35) proved (re-checked) on the loop.
    manifold_ratio : float
        The manifold (41') over c (``inf`` when not computed or not proved).
    iss_reason : str
        The certificate's own reason, or why it was not computed.
    scores : dict name → ModelScores
        Per model (``"robot"`` first).
    seconds : float
        Wall time of this candidate's checks (the LMIs excluded).
    cpu_seconds : float
        Their CPU time (this task's thread).
    """

    observer: ObserverChoice
    controller: ControllerChoice
    error: str | None = None
    rho_observer: float = math.nan
    rho_controller: float = math.nan
    radii: dict = field(default_factory=dict)
    proved: bool = False
    manifold_ratio: float = math.inf
    iss_reason: str = ""
    scores: dict = field(default_factory=dict)
    seconds: float = 0.0
    cpu_seconds: float = 0.0

    @property
    def key(self) -> tuple:
        """The candidate's identity (its choices), for ordering and lookup."""
        return (self.observer, self.controller)

    @property
    def stable_everywhere(self) -> bool:
        """The full-order loop is stable on the robot and every other model."""
        return bool(self.radii) and all(r < 1.0 for r in self.radii.values())

    @property
    def certified(self) -> bool:
        """Certified for the robot: designed, (35) proved with the manifold inside c, and
        stable on every model."""
        return self.error is None and self.stable_everywhere and self.proved and self.manifold_ratio < 1.0

    @property
    def max_radius(self) -> float:
        """The largest full-order spectral radius over the models (``inf`` without a loop)."""
        return max(self.radii.values()) if self.radii else math.inf


def _finite(x) -> float:
    return math.inf if x is None else float(x)


def design_observer_task(problem: Problem, choice: ObserverChoice) -> Designed:
    """(29) for one observer choice, with the config's fixed observer keys."""
    from ..lmi.scaling import design_observer_physical
    from ..threads import thread_limits

    t0, c0 = time.perf_counter(), time.thread_time()
    with thread_limits():
        try:
            res = design_observer_physical(problem.reduced, q_d=int(choice.disturbance_order),
                                           alpha_o=float(choice.decay_rate), kappa=float(choice.gain_bound),
                                           **problem.observer_options)
        except Exception as exc:   # every failure is the candidate's reason (module docstring)
            return Designed(choice, None, _reason("observer", exc), time.perf_counter() - t0,
                            time.thread_time() - c0)
    d = res.design
    gains = ObserverGains(A_o=d.A_o, B_o=d.B_o, C_o=res.C_o, K_o=res.K_o, q_d=int(d.q_d),
                          alpha_o=float(d.alpha_o), gamma_o=float(d.gamma_o),
                          spectral_radius=float(res.spectral_radius))
    return Designed(choice, gains, None, time.perf_counter() - t0, time.thread_time() - c0)


def design_controller_task(problem: Problem, choice: ControllerChoice) -> Designed:
    """(33'') for one controller choice, with the config's fixed controller keys."""
    from ..lmi.scaling import design_controller_physical
    from ..threads import thread_limits

    options = dict(problem.controller_options)
    if choice.reference_pole_factor is not None:
        options["pole_factor"] = float(choice.reference_pole_factor)
    t0, c0 = time.perf_counter(), time.thread_time()
    with thread_limits():
        try:
            res = design_controller_physical(problem.reduced, alpha_c=float(choice.decay_rate),
                                             kappa_c=float(choice.gain_bound), rho_u=float(choice.effort_penalty),
                                             condition_bound=float(choice.condition_bound), **options)
        except Exception as exc:   # every failure is the candidate's reason (module docstring)
            return Designed(choice, None, _reason("controller", exc), time.perf_counter() - t0,
                            time.thread_time() - c0)
    ref = res.reference
    gains = ControllerGains(A_s=ref.A_s, B_s=ref.B_s, C_s=ref.C_s, kind=str(ref.kind), L=res.L,
                            L_star=res.L_star, L_i=res.L_i, feedforward=res.feedforward,
                            alpha_c=float(res.design.alpha_c), spectral_radius=float(res.spectral_radius))
    return Designed(choice, gains, None, time.perf_counter() - t0, time.thread_time() - c0)


def _reason(what: str, exc: BaseException) -> str:
    from ..errors import SofttrackError

    text = str(exc).strip() or exc.__class__.__name__
    if not isinstance(exc, SofttrackError):
        text = f"{exc.__class__.__name__}: {text}"
    return f"{what}: {text}"


def loop_of(reduced, obs: ObserverGains, ctl: ControllerGains):
    """The :class:`~softtrack_cli.lmi.loop.LoopDesign` of two designs (as
    :func:`~softtrack_cli.codecs.design.loop_from_artifacts` rebuilds it from the stored
    artifacts: the same arrays)."""
    from ..lmi.loop import LoopDesign

    return LoopDesign(reduced=reduced, A_o=obs.A_o, B_o=obs.B_o, C_o=obs.C_o, K_o=obs.K_o, q_d=obs.q_d,
                      A_s=ctl.A_s, B_s=ctl.B_s, C_s=ctl.C_s, L=ctl.L, L_star=ctl.L_star, L_i=ctl.L_i,
                      feedforward=ctl.feedforward, alpha_o=obs.alpha_o, alpha_c=ctl.alpha_c,
                      reference_kind=ctl.kind)


def reference_inputs(problem: Problem, design) -> list[np.ndarray]:
    """The covered scenarios' reference inputs for ``design`` (shaped once for the
    model-following law; from the candidate's reference model otherwise)."""
    from ..simulate.scenarios import reference_input

    if problem.s_stars is not None:
        return list(problem.s_stars)
    return [reference_input(design, sc.wanted, problem.limits, shaping=problem.shaping)
            for sc in problem.scenarios]


def model_scores(problem: Problem, design, plant, s_stars) -> ModelScores:
    """Run the covered scenarios on one plant and reduce them to :class:`ModelScores`."""
    from ..simulate.closed_loop import simulate_closed_loop
    from ..simulate.metrics import scenario_metrics

    names = list(problem.tracked_names)
    push, settle, rms, umax, sat = None, None, None, 0.0, 0.0
    for sc, s_star in zip(problem.scenarios, s_stars):
        res = simulate_closed_loop(design, plant, s_star, problem.limits, feedforward=design.feedforward is not None,
                                   push=sc.push, **problem.loop_options)
        m = scenario_metrics(res, sc.wanted, names, push=sc.push, judged_from=sc.start,
                             tip_marker=problem.marker)
        if not m.finite:
            return ModelScores(push_recovery=math.inf if any(s.push is not None for s in problem.scenarios) else None,
                               settling=math.inf, rms_percent=math.inf)
        umax = max(umax, float(m.max_abs_u))
        sat = max(sat, float(max(m.saturation_fraction)) if m.saturation_fraction else 0.0)
        if sc.push is not None and m.push is not None:
            t = math.inf if not m.push.recovered else _finite(m.push.recovery_time)
            push = t if push is None else max(push, t)
        elif sc.kind == "point-to-point":
            tip = [a for a in m.axes if a.name.startswith(f"{problem.marker}.")]
            t = max((_finite(a.settling_time) for a in tip), default=math.inf)
            settle = t if settle is None else max(settle, t)
        if sc.push is None and sc.amplitude and m.tip_rms_error is not None:
            pct = 100.0 * float(m.tip_rms_error) / float(sc.amplitude)
            rms = pct if rms is None else max(rms, pct)
    return ModelScores(push_recovery=push, settling=settle, rms_percent=rms, max_abs_u=umax, saturation=sat)


def evaluate_task(problem: Problem, observer: Designed, controller: Designed) -> Evaluation:
    """Check and score one candidate (module docstring: cheapest first)."""
    from ..lmi.certificate import certify_iss
    from ..lmi.fullorder import modal_spectral_radius
    from ..threads import thread_limits

    base = Evaluation(observer=observer.choice, controller=controller.choice)
    errors = [d.error for d in (observer, controller) if d.error is not None]
    if errors:
        return replace(base, error="; ".join(errors))
    t0, c0 = time.perf_counter(), time.thread_time()
    ev = base

    def took() -> dict:
        return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.thread_time() - c0}

    with thread_limits():
        try:
            design = loop_of(problem.reduced, observer.gains, controller.gains)
            radii = {"robot": float(modal_spectral_radius(design, problem.robot).spectral_radius)}
            for name, plant in problem.others:
                radii[name] = float(modal_spectral_radius(design, plant).spectral_radius)
            ev = replace(base, rho_observer=observer.gains.spectral_radius,
                         rho_controller=controller.gains.spectral_radius, radii=radii)
            if not radii["robot"] < 1.0:
                return replace(ev, iss_reason="not computed: unstable on the robot",
                               **took())
            s_stars = reference_inputs(problem, design)
            scores = {"robot": model_scores(problem, design, problem.robot, s_stars)}
            for name, plant in problem.others:
                if radii[name] < 1.0:
                    scores[name] = model_scores(problem, design, plant, s_stars)
            ev = replace(ev, scores=scores)
            unstable = [n for n, r in radii.items() if not r < 1.0]
            if unstable:
                return replace(ev, iss_reason=f"not computed: unstable on {', '.join(unstable)}",
                               **took())
            s_bar = problem.s_bar
            if s_bar is None:
                s_bar = max((float(np.max(np.linalg.norm(s, axis=1))) for s in s_stars if s.size), default=0.0)
            iss = certify_iss(design, problem.eta, s_bar, workspace_level=problem.workspace_level,
                              reference_state_bound=problem.x_star_bound if design.follows_model else None,
                              **problem.certify_options)
            ratio = float(iss.radius_sq / problem.workspace_level) if iss.proved else math.inf
            return replace(ev, proved=bool(iss.proved), manifold_ratio=ratio, iss_reason=str(iss.reason or ""),
                           **took())
        except Exception as exc:   # a broken check is the candidate's reason, not the search's end
            return replace(ev, error=_reason("checks", exc), **took())
