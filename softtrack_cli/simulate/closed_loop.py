"""The designed loop on a plant, one sample at a time (method.md §8, Section VI-G).

Signals (``r`` reduced states, ``m`` cables, ``p_m`` measured and ``p_t`` tracked outputs,
``N = (q_d + 1) m`` disturbance states, ``m_s`` entries of ``s*``), at sample ``k``
(time ``t_k = k h``):

1. the plant's outputs ``y_m,k = C_m x_k``, ``y_t,k = C_t x_k`` (plus optional noise);
2. the control law (15), (20) from the estimates available at ``k`` ::

       u_k = −L* x_r*,k − L x̂_r,k − d̂_u,k − L_i x_i,k (+ N_ff s*_k)

3. the actuator limits: ``λ_k = clip(λ0 + u_k, λ_min, λ_max)``, applied ``ū_k = λ_k − λ0``;
4. the plant step under ``ū_k`` (held over ``[t_k, t_k + h)``) and the external force;
5. the observer (11) with the measurement and the *applied* input ::

       ξ_{k+1} = A_o ξ_k + B_o ū_k + K_o (y_m,k − C_o ξ_k),     ξ = (x̂_r, D̂_u)

6. the reference model (9) ``x_r*,k+1 = A_r* x_r*,k + B_r* s*_k``, ``y_t*,k = C_t* x_r*,k``;
7. the integrator (20) ``x_i,k+1 = x_i,k + (y_t,k − y_t*,k)`` with the anti-windup below.

This is the loop (21)–(24) that stages ``synth-controller`` and ``certify`` analyse: the
integrator increment at ``k`` is ``C̃ z_k`` and ``u_k`` uses ``ξ_k``, which was built from
``y_m,k−1`` (the observer (11) is a one-step predictor), so no algebraic loop exists.

Anti-windup (method.md §8: without it a 10 mm push drove the command to 101 N). Cables
only pull, so a cable can sit at ``λ_min`` or ``λ_max`` for a long time. Two parts:

- The observer is fed the applied input ``ū``, never the command ``u``: the estimate of the
  plant and of ``d_u`` stays that of the real robot, so ``d̂_u`` does not wind up when a cable
  saturates (feeding ``u`` would make ``d̂_u`` absorb ``ū − u``, and the law ``−d̂_u`` would
  push the command further out).
- The integrator, in one of the modes of :data:`ANTI_WINDUP_MODES`:

  ``"back-calculation"`` (default): ``x_i,k+1 = x_i,k + (y_t,k − y_t*,k) + K_aw (ū_k − u_k)``
  with ``K_aw = −k_aw L_i⁺`` (``L_i⁺`` the pseudo-inverse, (p_t, m)). The correction changes
  the next command by ``−L_i K_aw (ū − u) = k_aw Π (ū − u)``, ``Π = L_i L_i⁺`` the
  projector on the range of ``L_i`` (``Π = I`` for a square tracking problem): with
  ``k_aw = 1`` the integral part of a saturated command is pulled back to the limit in one
  sample, and nothing happens while no cable saturates.

  ``"conditional"`` (conditional integration, MIMO clamping): the increment ``Δ`` is
  applied except its part that would drive a saturated cable further into its limit: with
  ``S`` the cables at a limit for which ``(−L_i Δ)_j`` points outward, ``Δ`` is replaced by
  ``Δ − L_S⁺ L_S Δ`` (``L_S`` the rows ``S`` of ``L_i``), so the saturated cables do not see
  the increment and the other directions keep integrating.

  ``"none"``: the plain integrator (20), for comparison.

Plants: :mod:`softtrack_cli.simulate.loop_plants`; loads and pushes:
:mod:`softtrack_cli.model.loads`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..errors import InputError, ParameterError
from ..fem.types import MechanicalModel, TensionLimits
from ..lmi.loop import LoopDesign
from ..model.loads import finite_vector, force_coordinates
# the per-sample controller, its anti-windup and limits live in the runtime (one home)
from ..runtime import (  # noqa: F401  (re-exported: simulate's names for them)
    ANTI_WINDUP_MODES,
    DEFAULT_ANTI_WINDUP,
    DEFAULT_BACK_CALCULATION_GAIN,
    PINV_RTOL,
    SATURATION_TOL,
    Controller,
    ControllerBundle,
    anti_windup_gain,
    clip_command,
)
from ..runtime import conditional_increment as _conditional_increment  # noqa: F401

#: Relative residual under which the tracked rows are taken as combinations of the
#: measured rows (``C_t = T C_m``), so that measurement noise reaches the tracked outputs
#: consistently (the same sensor), rather than as independent noise.
TRACKED_FROM_MEASURED_RTOL = 1e-9

#: Progress is reported every this many samples.
PROGRESS_EVERY = 25


# ----------------------------------------------------------------------------------------
# Actuator limits
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActuatorLimits(TensionLimits):
    """Cable tensions ``λ = λ0 + u`` within ``[λ_min, λ_max]`` (method.md §4, §8).

    Attributes
    ----------
    pretension : (m,) float, N
        ``λ0``, the tension at the linearisation point.
    tension_min, tension_max : (m,) float, N
        ``λ_min ≤ λ0 ≤ λ_max``; cables only pull, so ``λ_min ≥ 0``.
    """

    pretension: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray

    def __post_init__(self) -> None:
        lam0 = np.atleast_1d(np.asarray(self.pretension, dtype=float))
        m = lam0.size
        lo = finite_vector(self.tension_min, m, "tension_min")
        hi = finite_vector(self.tension_max, m, "tension_max")
        lam0 = finite_vector(lam0, m, "pretension")
        if np.any(lo < 0):
            raise InputError(f"tension_min must be ≥ 0 (cables only pull), got {lo}")
        if np.any(lo > lam0) or np.any(lam0 > hi):
            raise InputError(f"need tension_min ≤ pretension ≤ tension_max per cable, got "
                             f"{lo}, {lam0}, {hi} N")
        object.__setattr__(self, "pretension", lam0)
        object.__setattr__(self, "tension_min", lo)
        object.__setattr__(self, "tension_max", hi)

    @classmethod
    def from_mechanical(cls, mech: MechanicalModel) -> "ActuatorLimits":
        """The limits stored with the model of stage ``assemble``."""
        return cls(mech.pretension, mech.tension_min, mech.tension_max)

    @classmethod
    def unlimited(cls, m: int) -> "ActuatorLimits":
        """No limits (``λ_min = −∞`` is not physical: for linear checks only)."""
        obj = object.__new__(cls)
        object.__setattr__(obj, "pretension", np.zeros(m))
        object.__setattr__(obj, "tension_min", np.full(m, -np.inf))
        object.__setattr__(obj, "tension_max", np.full(m, np.inf))
        return obj

    def clip(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Applied input and saturation flags of a command ``u`` (m,) N.

        Returns
        -------
        u_applied : (m,) float, N
            ``clip(λ0 + u, λ_min, λ_max) − λ0``.
        flags : (m,) int8
            −1 at ``λ_min``, +1 at ``λ_max``, 0 inside.
        """
        return clip_command(u, self.u_min, self.u_max)


def _check_run(plant, T: int, forces: np.ndarray) -> None:
    """A plant that covers only some runs (the horizons of :class:`ImpulseResponsePlant`)
    refuses the others."""
    check = getattr(plant, "check_run", None)
    if check is not None:
        check(T, forces)


def _check_push(plant, push) -> None:
    """A push needs its force in the directions the plant carries (and a load matrix)."""
    if push is not None:
        force_coordinates(plant.force_basis, push.force, "push")


# ----------------------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClosedLoopResult:
    """Time series of one run; ``T`` control periods, samples ``t_k = k h``, ``k = 0 … T``.

    Attributes
    ----------
    t : (T+1,) float, s
    y_t : (T+1, p_t) float
        Tracked outputs of the plant (noise-free), m for the tip rows.
    y_m : (T+1, p_m) float
        Measured outputs of the plant (noise-free).
    y_m_sensed : (T+1, p_m) float
        What the observer received (with the noise).
    y_ref : (T+1, p_t) float or None
        Reference model output ``y_t* = C_t* x_r*`` (None in open loop).
    s_star : (T, m_s) float or None
        Reference input.
    u_command : (T, m) float, N
        The control law's ``u`` before the limits (the open-loop input in open loop).
    u : (T, m) float, N
        Applied ``ū = λ − λ0``.
    tension : (T, m) float, N
        ``λ = λ0 + ū``.
    saturation : (T, m) int8
        −1 at ``λ_min``, +1 at ``λ_max``, 0 inside.
    x_i : (T+1, p_t) float or None
        Integrator state.
    x_hat : (T+1, r) float or None
        Observer estimate ``x̂_r``.
    d_hat : (T+1, m) float or None
        Estimated input disturbance ``d̂_u``.
    x_r : (T+1, r) float or None
        The plant's reduced state ``W_rᵀ x`` (None without a basis).
    force : (T, 3) float, N
        External force.
    h : float, s
    info : dict
        Options used (anti-windup, feedforward, noise, plant kind).
    """

    t: np.ndarray
    y_t: np.ndarray
    y_m: np.ndarray
    y_m_sensed: np.ndarray
    y_ref: np.ndarray | None
    s_star: np.ndarray | None
    u_command: np.ndarray
    u: np.ndarray
    tension: np.ndarray
    saturation: np.ndarray
    x_i: np.ndarray | None
    x_hat: np.ndarray | None
    d_hat: np.ndarray | None
    x_r: np.ndarray | None
    force: np.ndarray
    h: float
    info: dict = field(default_factory=dict)

    @property
    def T(self) -> int:
        """Number of control periods."""
        return self.u.shape[0]


def _check_design(design: LoopDesign, plant) -> None:
    if abs(design.reduced.h - plant.h) > 1e-12 * plant.h:
        raise InputError(f"the loop was designed at h = {design.reduced.h} s, the plant runs at "
                         f"h = {plant.h} s")
    if plant.m != design.m:
        raise InputError(f"the loop has m = {design.m} inputs, the plant {plant.m} cables")
    if plant.p_m != design.C_o.shape[0]:
        raise InputError(f"the observer uses p_m = {design.C_o.shape[0]} measured outputs, the "
                         f"plant has {plant.p_m}")
    if plant.p_t != design.p_t:
        raise InputError(f"the controller tracks p_t = {design.p_t} outputs, the plant has {plant.p_t}")


def _noise_model(plant, noise_std) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Per-row noise standard deviation on y_m and the map ``T`` with ``C_t = T C_m``."""
    if noise_std is None:
        return None, None
    std = finite_vector(noise_std, plant.p_m, "noise_std")
    if np.any(std < 0):
        raise InputError(f"noise_std must be ≥ 0, got {std}")
    Cm, Ct = sp.csr_matrix(plant.C_m), sp.csr_matrix(plant.C_t)
    G = (Cm @ Cm.T).toarray()
    R = (Ct @ Cm.T).toarray()
    Tmap = np.linalg.lstsq(G, R.T, rcond=None)[0].T  # (p_t, p_m)
    resid = Ct - sp.csr_matrix(Tmap) @ Cm
    scale = max(abs(Ct).max(), np.finfo(float).tiny)
    if resid.nnz and abs(resid).max() > TRACKED_FROM_MEASURED_RTOL * scale:
        Tmap = None  # not the same sensor: independent noise of the mean std on y_t
    return std, Tmap


def simulate_closed_loop(
    design: LoopDesign,
    plant,
    s_star: np.ndarray,
    limits: ActuatorLimits,
    *,
    feedforward: bool | None = None,
    anti_windup: str = DEFAULT_ANTI_WINDUP,
    back_calculation_gain: float = DEFAULT_BACK_CALCULATION_GAIN,
    push: Push | None = None,
    noise_std: float | np.ndarray | None = None,
    seed: int = 0,
    progress: Callable[[str, float], None] | None = None,
) -> ClosedLoopResult:
    """Run the observer (11), reference model (9), integrator (20) and law (15) on a plant.

    Parameters
    ----------
    design : LoopDesign
        Every matrix of the designed loop.
    plant : FullOrderPlant or ReducedPlant
        Sampled at ``h``; starts at rest, as do the observer, the reference model and the
        integrator.
    s_star : (T, m_s) float
        Reference input ``s*_k`` of (9), ``k = 0 … T−1`` (:func:`~softtrack_cli.simulate.
        scenarios.reference_input` maps a wanted trajectory to it).
    limits : ActuatorLimits
        ``λ = λ0 + u`` clipped to ``[λ_min, λ_max]`` (``ActuatorLimits.unlimited`` for a
        purely linear run).
    feedforward : bool or None
        Add ``u_ff = N_ff s*``. None: on when the design has ``N_ff``. True needs it.
    anti_windup : {"back-calculation", "conditional", "none"}
        Integrator anti-windup (module docstring).
    back_calculation_gain : float in (0, 2)
        ``k_aw``.
    push : Push or None
        External force (the plant needs a load matrix).
    noise_std : float or (p_m,) float or None
        Standard deviation of white Gaussian noise on each measured output (their units);
        the tracked outputs get the same noise through ``C_t = T C_m`` when they are
        combinations of the measured rows, else independent noise of the mean std.
    seed : int
        Seed of the noise generator (``numpy.random.default_rng``).
    progress : callable(message, fraction) or None

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    InputError
        Inconsistent sizes (design against plant, ``s_star``), an unknown anti-windup mode.
    ParameterError
        ``feedforward=True`` with a design that has none.
    """
    _check_design(design, plant)
    s_star = np.asarray(s_star, float)
    ms = design.B_s.shape[1]
    if s_star.ndim != 2 or s_star.shape[1] != ms:
        raise InputError(f"s_star must have shape (T, {ms}), got {s_star.shape}")
    if limits.m != design.m:
        raise InputError(f"limits are for {limits.m} cables, the loop has {design.m}")
    if anti_windup not in ANTI_WINDUP_MODES:
        raise InputError(f"anti_windup must be one of {ANTI_WINDUP_MODES}, got {anti_windup!r}")
    if not 0.0 < back_calculation_gain < 2.0:
        raise InputError(f"back_calculation_gain must lie in (0, 2), got {back_calculation_gain}")
    if feedforward is None:
        feedforward = design.feedforward is not None
    if feedforward and design.feedforward is None:
        raise ParameterError("feedforward", "on, but the design has no feedforward matrix N_ff "
                             "(design the controller with feedforward, or turn it off)")
    T = s_star.shape[0]
    h, r, m, p_t = plant.h, design.r, design.m, design.p_t
    n_o = design.n_observer
    forces = push.series(T, h) if push is not None else np.zeros((T, 3))
    _check_push(plant, push)
    _check_run(plant, T, forces)
    std, Tmap = _noise_model(plant, noise_std)
    rng = np.random.default_rng(seed)

    # the controller is the runtime's (softtrack_cli/runtime.py): what runs on the robot runs here
    bundle = ControllerBundle.from_loop(design, limits, feedforward=feedforward, anti_windup=anti_windup,
                                        back_calculation_gain=back_calculation_gain)
    controller = Controller(bundle)

    p_m = design.C_o.shape[0]
    y_t = np.empty((T + 1, p_t))
    y_m = np.empty((T + 1, p_m))
    y_ms = np.empty((T + 1, p_m))
    y_ref = np.empty((T + 1, p_t))
    u_cmd = np.empty((T, m))
    u_app = np.empty((T, m))
    sat = np.empty((T, m), dtype=np.int8)
    x_i_hist = np.empty((T + 1, p_t))
    xi_hist = np.empty((T + 1, n_o))
    x_r_hist = None

    state = plant.initial()
    xr0 = plant.reduced_state(state)
    if xr0 is not None:
        x_r_hist = np.empty((T + 1, xr0.size))
    for k in range(T + 1):
        ym, yt = plant.outputs(state)
        y_m[k], y_t[k] = ym, yt
        if std is not None:
            noise = std * rng.standard_normal(p_m)
            ym_s = ym + noise
            yt_s = yt + (Tmap @ noise if Tmap is not None
                         else float(np.mean(std)) * rng.standard_normal(p_t))
        else:
            ym_s, yt_s = ym, yt
        y_ms[k] = ym_s
        y_ref[k] = controller.reference_output()
        x_i_hist[k] = controller.integrator
        xi_hist[k] = controller.observer_state
        if x_r_hist is not None:
            x_r_hist[k] = plant.reduced_state(state)
        if k == T:
            break
        # one sample of the controller: law (15), (20), limits, observer (11) fed the applied
        # input, integrator (20) with anti-windup, reference (9)
        controller.step_with_s_star(ym_s, s_star[k], tracked=yt_s)
        rec = controller.last
        u_cmd[k], u_app[k], sat[k] = rec.command, rec.applied, rec.saturation
        state = plant.step(state, rec.applied, forces[k] if plant.n_force else None)
        if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
            progress("closed loop", (k + 1) / T)
    if progress is not None:
        progress("closed loop", 1.0)
    return ClosedLoopResult(
        t=np.arange(T + 1) * h, y_t=y_t, y_m=y_m, y_m_sensed=y_ms, y_ref=y_ref, s_star=s_star.copy(),
        u_command=u_cmd, u=u_app, tension=limits.pretension[None, :] + u_app, saturation=sat,
        x_i=x_i_hist, x_hat=xi_hist[:, :r], d_hat=xi_hist[:, r:r + m], x_r=x_r_hist,
        force=forces, h=h,
        info={"mode": "closed-loop", "anti_windup": anti_windup,
              "back_calculation_gain": float(back_calculation_gain) if bundle.K_aw is not None else None,
              "feedforward": bool(feedforward), "noise_std": None if std is None else std.tolist(),
              "seed": int(seed), "plant": getattr(plant, "kind", "reduced"),
              "push": None if push is None else {"force": push.force.tolist(), "start": push.start,
                                                 "duration": push.duration}})


def simulate_open_loop(
    plant,
    inputs: np.ndarray,
    limits: ActuatorLimits,
    *,
    push: Push | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> ClosedLoopResult:
    """Apply an input sequence without feedback (the open-loop baseline, Fig. 5–6).

    Parameters
    ----------
    plant : FullOrderPlant or ReducedPlant
    inputs : (T, m) float, N
        ``u_k``, clipped to the tension limits before they are applied.
    limits : ActuatorLimits
    push : Push or None
    progress : callable or None

    Returns
    -------
    ClosedLoopResult
        The controller's signals (``y_ref``, ``x_i``, ``x_hat``, ``d_hat``, ``s_star``) are None.
    """
    U = np.asarray(inputs, float)
    if U.ndim != 2 or U.shape[1] != plant.m:
        raise InputError(f"open-loop inputs must have shape (T, {plant.m}), got {U.shape}")
    T, m = U.shape
    forces = push.series(T, plant.h) if push is not None else np.zeros((T, 3))
    _check_push(plant, push)
    _check_run(plant, T, forces)
    state = plant.initial()
    y_t = np.empty((T + 1, plant.p_t))
    y_m = np.empty((T + 1, plant.p_m))
    u_app = np.empty((T, m))
    sat = np.empty((T, m), dtype=np.int8)
    xr0 = plant.reduced_state(state)
    x_r = None if xr0 is None else np.empty((T + 1, xr0.size))
    for k in range(T + 1):
        y_m[k], y_t[k] = plant.outputs(state)
        if x_r is not None:
            x_r[k] = plant.reduced_state(state)
        if k == T:
            break
        ub, flags = limits.clip(U[k])
        u_app[k], sat[k] = ub, flags
        state = plant.step(state, ub, forces[k] if plant.n_force else None)
        if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
            progress("open loop", (k + 1) / T)
    return ClosedLoopResult(
        t=np.arange(T + 1) * plant.h, y_t=y_t, y_m=y_m, y_m_sensed=y_m.copy(), y_ref=None,
        s_star=None, u_command=U.copy(), u=u_app, tension=limits.pretension[None, :] + u_app,
        saturation=sat, x_i=None, x_hat=None, d_hat=None, x_r=x_r, force=forces, h=plant.h,
        info={"mode": "open-loop", "plant": getattr(plant, "kind", "reduced"),
              "push": None if push is None else {"force": push.force.tolist(), "start": push.start,
                                                 "duration": push.duration}})

