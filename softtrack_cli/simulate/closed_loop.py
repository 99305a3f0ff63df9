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

Plants. :class:`FullOrderPlant` is the robot: the accurate generalised-α integration of the
full M, D, K (default, :class:`~softtrack_cli.simulate.plant.AccuratePlant`) or the paper's
backward-Euler descriptor model (option); an external force ``f = L_f F`` (``L_f`` (n, 3),
``F`` (3,) N) enters exactly like ``Hᵀu``, as extra input columns ``[H; (L_f B_F)ᵀ]``. ``B_F``
(3, q) is an orthonormal basis of the force directions the plant will be pushed along
(:func:`force_directions`; all three by default): a force ``F = B_F c`` in that span enters
as ``c = B_Fᵀ F``, so a run whose pushes all share one direction needs one load column, not
three (the same nodal forces ``L_f F``).
:class:`ImpulseResponsePlant` is the same full-order plant started at rest, run as the
convolution with its sampled impulse responses (computed once by the stepper, every mode
kept, truncated when their energy has decayed to ``IMPULSE_TOL²``): one period then costs a
small dense product instead of ``substeps`` sparse solves, which is what lets many scenarios
of 10 s run hundreds of times faster than real time. :class:`ReducedPlant` is the reduced
model itself (a check of the loop's wiring: the run must match the linear loop prediction
exactly).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
import scipy.sparse as sp

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import IMPULSE_TOL
from ..errors import InputError, ParameterError
from ..fem.types import MechanicalModel, TensionLimits
from ..lmi.loop import LoopDesign
from ..reduction.types import ReducedModel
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
from .plant import ImpulsePrefix, PlantState, mechanical_energy

#: Relative residual under which the tracked rows are taken as combinations of the
#: measured rows (``C_t = T C_m``), so that measurement noise reaches the tracked outputs
#: consistently (the same sensor), rather than as independent noise.
TRACKED_FROM_MEASURED_RTOL = 1e-9

#: Progress is reported every this many samples.
PROGRESS_EVERY = 25

#: Default longest impulse response, in periods (200 s at 25 Hz): a 1 % damped 1 Hz mode
#: decays to 1e-9 in 330 s, beyond this; such a plant is refused, not truncated.
IMPULSE_MAX_PERIODS = 5000

#: A force lies in a plant's force directions when its part outside their span is at most
#: this fraction of its norm: rounding of ``B_F B_Fᵀ F`` is ~1e-16, and any real component
#: outside the span (one the plant would silently drop) is far larger.
FORCE_SPAN_RTOL = 1e-12


def _vector(value, m: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise InputError(f"{name} must be a scalar or have shape ({m},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {arr}")
    return arr


# ----------------------------------------------------------------------------------------
# Actuator limits and the external force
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
        lo = _vector(self.tension_min, m, "tension_min")
        hi = _vector(self.tension_max, m, "tension_max")
        lam0 = _vector(lam0, m, "pretension")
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


def point_load(mech: MechanicalModel, marker: str = "tip") -> sp.csr_matrix:
    """Load matrix of a point force at a marker: ``L_f = C_markerᵀ``, (n, 3) sparse.

    A force ``F`` (3,) N at the marker point, distributed to the nodes of its tetrahedron by
    the barycentric weights, is the work-conjugate of the marker's displacement: nodal
    forces ``C_markerᵀ F``. The rows ``<marker>.x/.y/.z`` are taken from ``C_m`` or ``C_t``.

    Raises
    ------
    InputError
        The model has no rows ``<marker>.x``, ``.y``, ``.z``.
    """
    rows = []
    for axis in "xyz":
        name = f"{marker}.{axis}"
        if name in mech.measured_names:
            rows.append(mech.C_m.getrow(mech.measured_names.index(name)))
        elif name in mech.tracked_names:
            rows.append(mech.C_t.getrow(mech.tracked_names.index(name)))
        else:
            raise InputError(
                f"push: the model has no output row {name!r} (measured {list(mech.measured_names)}, "
                f"tracked {list(mech.tracked_names)}); add {marker}.x/.y/.z to the outputs")
    return sp.vstack(rows, format="csr").T.tocsr()


def region_load(nodes: np.ndarray, free_dofs: np.ndarray, center: np.ndarray,
                radius: float) -> sp.csr_matrix:
    """Load matrix of a force spread evenly over the free nodes within ``radius`` of a point.

    Parameters
    ----------
    nodes : (N, 3) float, m
        The model's nodes: the mesh nodes, or for a P2 model its vertices then mid-edge nodes
        (``softtrack_cli.fem.p2.QuadraticTets.nodes``, the numbering of its ``free_dofs``).
    free_dofs : (n,) int
        Global DOF indices ``3 node + axis`` of the model's free DOFs.
    center : (3,) float, m
        E.g. a marker's point.
    radius : float, m
        Nodes with ``‖X − center‖ ≤ radius`` share the force equally.

    Returns
    -------
    (n, 3) csr_matrix
        Nodal forces ``L_f F`` sum to ``F`` (the resultant is the force asked for).

    Raises
    ------
    InputError
        No free node within the radius.
    """
    nodes = np.asarray(nodes, float)
    free_dofs = np.asarray(free_dofs, np.int64)
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"push radius must be positive, got {radius!r} m")
    dist = np.linalg.norm(nodes - np.asarray(center, float)[None, :], axis=1)
    position = np.full(3 * len(nodes), -1, dtype=np.int64)
    position[free_dofs] = np.arange(free_dofs.size)
    picked = [i for i in np.flatnonzero(dist <= radius) if position[3 * i] >= 0]
    if not picked:
        raise InputError(f"push: no free node within {radius:g} m of {np.asarray(center).tolist()} "
                         f"(nearest at {dist.min():.3g} m)")
    w = 1.0 / len(picked)
    rows, cols = [], []
    for i in picked:
        for axis in range(3):
            rows.append(position[3 * i + axis])
            cols.append(axis)
    return sp.csr_matrix((np.full(len(rows), w), (rows, cols)), shape=(free_dofs.size, 3))


def force_directions(forces) -> np.ndarray:
    """An orthonormal basis ``B_F`` of the span of the forces a run will apply, (3, q).

    Coordinate axes are taken exactly when the forces span the coordinate subspace of the
    axes they use (one push along y: ``B_F = e_y``, so ``c = F_y`` and the load column is
    column y of ``L_f``, without rounding); otherwise the right singular vectors of the
    stacked forces.

    Parameters
    ----------
    forces : iterable of (3,) float, N
        Zero forces are ignored.

    Returns
    -------
    (3, q) float, ``q ∈ {0, 1, 2, 3}``
        ``B_Fᵀ B_F = I``; ``q = 0`` when no force is nonzero.
    """
    rows = [_vector(f, 3, "force") for f in forces]
    F = np.array([f for f in rows if np.any(f)]).reshape(-1, 3)
    if F.shape[0] == 0:
        return np.zeros((3, 0))
    sv = np.linalg.svd(F, compute_uv=False)
    rank = int(np.sum(sv > FORCE_SPAN_RTOL * sv[0]))
    axes = np.flatnonzero(np.any(F != 0.0, axis=0))
    if axes.size == rank:
        return np.eye(3)[:, axes]
    return np.linalg.svd(F)[2][:rank].T


def force_coordinates(basis: np.ndarray, force: np.ndarray | None, where: str) -> np.ndarray:
    """``c = B_Fᵀ F`` for a force in the span of ``basis`` (3, q), (q,) N.

    Raises
    ------
    InputError
        ``F`` has a part outside the span: the plant was built without that load direction.
    """
    basis = np.asarray(basis, float)
    if force is None:
        return np.zeros(basis.shape[1])
    F = np.asarray(force, float).reshape(-1)
    c = basis.T @ F
    outside = np.linalg.norm(F - basis @ c)
    if outside > FORCE_SPAN_RTOL * np.linalg.norm(F):
        if basis.shape[1] == 0:
            raise InputError(f"{where}: this plant was built without a load matrix: pass load= to "
                             "apply an external force")
        raise InputError(
            f"{where}: the force {F.tolist()} N is not in the plant's force directions "
            f"{np.round(basis.T, 12).tolist()} (part outside {outside:.3g} N); build the plant with "
            "force_basis=force_directions(all the forces of the run)")
    return c


def first_load_period(forces: np.ndarray) -> int | None:
    """The first period of ``forces`` ((T, 3), N) with a nonzero force, or None."""
    loaded = np.flatnonzero(np.any(np.asarray(forces) != 0.0, axis=1))
    return int(loaded[0]) if loaded.size else None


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


@dataclass(frozen=True)
class Push:
    """An external force held on the tip region over a time window.

    Attributes
    ----------
    force : (3,) float, N
        ``F``; nodal forces ``L_f F`` (the plant's load matrix).
    start : float, s
        The force acts on every sample ``t_k ∈ [start, start + duration)`` (held over each
        period, like the input).
    duration : float, s
    """

    force: np.ndarray
    start: float
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "force", _vector(self.force, 3, "push force"))
        if not (np.isfinite(self.start) and self.start >= 0):
            raise InputError(f"push start must be ≥ 0 s, got {self.start!r}")
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise InputError(f"push duration must be > 0 s, got {self.duration!r}")

    @property
    def end(self) -> float:
        """``start + duration``, s."""
        return self.start + self.duration

    def series(self, T: int, h: float) -> np.ndarray:
        """The held force at samples ``0 … T−1``, (T, 3) N."""
        t = np.arange(T) * h
        on = (t >= self.start - 1e-9 * h) & (t < self.end - 1e-9 * h)
        return on[:, None] * self.force[None, :]


# ----------------------------------------------------------------------------------------
# Plants
# ----------------------------------------------------------------------------------------
class LoopPlant(Protocol):
    """What :func:`simulate_closed_loop` needs of a plant."""

    h: float
    m: int
    p_m: int
    p_t: int
    n_force: int
    force_basis: np.ndarray  # (3, n_force): the force directions it carries

    def initial(self):
        """The rest state."""

    def step(self, state, u: np.ndarray, force: np.ndarray | None):
        """One period ``h`` with ``u`` (m,) N held and the external force (3,) N."""

    def outputs(self, state) -> tuple[np.ndarray, np.ndarray]:
        """``(y_m, y_t)`` of a state, (p_m,), (p_t,)."""

    def reduced_state(self, state) -> np.ndarray | None:
        """``x_r = W_rᵀ x`` (r,), or None when the plant has no reduced basis."""


class FullOrderPlant:
    """The full-order robot: accurate (generalised-α, default) or backward Euler (option).

    Build it with :meth:`accurate` or :meth:`backward_euler`. The state is the internal state
    of the integrator; the outputs act on ``q``.

    Parameters
    ----------
    stepper : AccuratePlant or DiscreteSystem
        Built with the input matrix ``[H; (L_f B_F)ᵀ]`` (m + n_force rows).
    C_m : (p_m, n) sparse
    C_t : (p_t, n) sparse
    m : int
        Cables (the first ``m`` inputs of ``stepper``).
    W : (2n, r) float or None
        Effective left basis of the reduced model, for ``x_r = Wᵀ x`` (the manifold check).
    kind : {"accurate", "backward-euler"}
    force_basis : (3, n_force) float or None
        ``B_F``: the force directions of the load columns (None: the first ``n_force``
        coordinate axes, i.e. ``I_3`` for a 3-column load).
    """

    def __init__(self, stepper, C_m, C_t, m: int, W: np.ndarray | None, kind: str,
                 M=None, K=None, force_basis: np.ndarray | None = None) -> None:
        self.stepper = stepper
        self.M = None if M is None else sp.csr_matrix(M)
        self.K = None if K is None else sp.csr_matrix(K)
        self.C_m = sp.csr_matrix(C_m)
        self.C_t = sp.csr_matrix(C_t)
        self.m = int(m)
        self.n = self.C_m.shape[1]
        self.h = float(stepper.h if kind == "accurate" else stepper.model.h)
        self.n_force = int(stepper.m - m)
        if force_basis is None:
            force_basis = np.eye(3)[:, :self.n_force]
        self.force_basis = np.asarray(force_basis, float).reshape(3, -1)
        if self.force_basis.shape[1] != self.n_force:
            raise InputError(f"force_basis has {self.force_basis.shape[1]} columns, the plant "
                             f"{self.n_force} load inputs")
        self.kind = kind
        if W is not None:
            W = np.asarray(W, float)
            if W.shape[0] != 2 * self.n:
                raise InputError(f"reduced basis W has {W.shape[0]} rows, the plant has 2n = {2 * self.n}")
        self.W = W
        self.p_m, self.p_t = self.C_m.shape[0], self.C_t.shape[0]

    @staticmethod
    def _input_matrix(mech: MechanicalModel, load, force_basis) -> tuple[sp.csr_matrix, np.ndarray]:
        """``[H; (L_f B_F)ᵀ]`` and ``B_F`` (3, q)."""
        if load is None:
            if force_basis is not None and np.asarray(force_basis).size:
                raise InputError("force_basis needs a load matrix (load=)")
            return sp.csr_matrix(mech.H), np.zeros((3, 0))
        load = sp.csr_matrix(load)
        if load.shape != (mech.n, 3):
            raise InputError(f"push load matrix has shape {load.shape}, expected (n, 3) = ({mech.n}, 3)")
        if force_basis is None:
            basis = np.eye(3)
        else:
            basis = np.asarray(force_basis, float).reshape(3, -1)
            if not np.allclose(basis.T @ basis, np.eye(basis.shape[1]), rtol=0, atol=FORCE_SPAN_RTOL):
                raise InputError("force_basis must have orthonormal columns (force_directions)")
        if basis.shape[1] == 0:
            return sp.csr_matrix(mech.H), basis
        columns = load if basis.shape[1] == 3 and np.array_equal(basis, np.eye(3)) else load @ sp.csr_matrix(basis)
        return sp.vstack([sp.csr_matrix(mech.H), sp.csr_matrix(columns).T], format="csr"), basis

    @classmethod
    def accurate(cls, mech: MechanicalModel, h: float, *, substeps: int | None = None,
                 rho_inf: float | None = None, backend: str = "auto", load=None,
                 force_basis: np.ndarray | None = None, W: np.ndarray | None = None,
                 threads: int | None = None, input_jump: str | None = None) -> "FullOrderPlant":
        """The accurate plant (method.md §8): generalised-α, ``substeps`` per period, ZOH.

        Parameters
        ----------
        mech : MechanicalModel
        h : float, s
            Control period.
        substeps, rho_inf : optional
            Defaults of :mod:`softtrack_cli.simulate.plant`.
        backend : {"auto", "cholmod", "cvxopt", "splu"}
        load : (n, 3) sparse or None
            Load matrix of the external force (:func:`point_load`, :func:`region_load`).
        force_basis : (3, q) float or None
            ``B_F``, orthonormal: only the load directions ``L_f B_F`` become inputs
            (:func:`force_directions` of the run's forces). None: all three.
        W : (2n, r) float or None
            Reduced basis for ``x_r = Wᵀ x``.
        threads : int or None
            Threads of the stepper (:class:`~softtrack_cli.simulate.plant.AccuratePlant`).
        input_jump : {"exact", "filtered"} or None
            The acceleration jump at a period boundary (default
            :data:`~softtrack_cli.simulate.plant.DEFAULT_INPUT_JUMP`).
        """
        from .plant import DEFAULT_INPUT_JUMP, DEFAULT_RHO_INF, DEFAULT_SUBSTEPS, AccuratePlant

        B_in, basis = cls._input_matrix(mech, load, force_basis)
        stepper = AccuratePlant(
            mech.M, mech.D, mech.K, B_in, h,
            substeps=DEFAULT_SUBSTEPS if substeps is None else substeps,
            rho_inf=DEFAULT_RHO_INF if rho_inf is None else rho_inf, backend=backend,
            rayleigh=(mech.rayleigh_mass, mech.rayleigh_stiffness), threads=threads,
            input_jump=DEFAULT_INPUT_JUMP if input_jump is None else input_jump)
        return cls(stepper, mech.C_m, mech.C_t, mech.m, W, "accurate", M=mech.M, K=mech.K,
                   force_basis=basis)

    @classmethod
    def backward_euler(cls, mech: MechanicalModel, h: float, *, scheme: str = "exact",
                       backend: str = "auto", load=None, force_basis: np.ndarray | None = None,
                       W: np.ndarray | None = None) -> "FullOrderPlant":
        """The design model as the plant: backward Euler at ``h`` (method.md §2; an option)."""
        from ..model.descriptor import DescriptorModel, DiscreteSystem

        B_in, basis = cls._input_matrix(mech, load, force_basis)
        model = DescriptorModel(M=mech.M, K=mech.K, D=mech.D, H=B_in,
                                C_m=mech.C_m, C_t=mech.C_t, h=h, scheme=scheme)
        return cls(DiscreteSystem(model, backend=backend), mech.C_m, mech.C_t, mech.m, W,
                   "backward-euler", M=mech.M, K=mech.K, force_basis=basis)

    def close(self) -> None:
        """Stop the stepper's worker threads, if it has any."""
        close = getattr(self.stepper, "close", None)
        if close is not None:
            close()

    def initial(self):
        """The rest state."""
        if self.kind == "accurate":
            return self.stepper.zero_state(1)
        return np.zeros((2 * self.n, 1))

    def _augmented(self, u: np.ndarray, force: np.ndarray | None) -> np.ndarray:
        u = np.asarray(u, float).reshape(-1)
        c = force_coordinates(self.force_basis, force, "plant step")
        return np.concatenate([u, c])[:, None]

    def step(self, state, u: np.ndarray, force: np.ndarray | None = None):
        """One control period: ``substeps`` solves with ``S_α`` (accurate) or one with ``S``."""
        U = self._augmented(u, force)
        return self.stepper.step(state, U)

    def _q(self, state) -> np.ndarray:
        if self.kind == "accurate":
            return state.q[:, 0]
        return state[self.n:, 0]

    def outputs(self, state) -> tuple[np.ndarray, np.ndarray]:
        """``(C_m q, C_t q)``, m (and the units of the cable rows)."""
        q = self._q(state)
        return self.C_m @ q, self.C_t @ q

    def sampled(self, state) -> np.ndarray:
        """``x = (v, q)``, (2n,)."""
        if self.kind == "accurate":
            return np.concatenate([state.v[:, 0], state.q[:, 0]])
        return state[:, 0].copy()

    def reduced_state(self, state) -> np.ndarray | None:
        """``x_r = W_rᵀ x`` (r,) or None without a basis."""
        if self.W is None:
            return None
        return self.W.T @ self.sampled(state)


class ImpulseResponsePlant:
    """The full-order plant started at rest, through its sampled impulse response.

    The plant is linear and time invariant and every scenario starts at rest, so its outputs
    at the samples are exactly the discrete convolution ::

        y_k = Σ_{j=1}^{k} Y_j w_{k−j},     w = (u, B_Fᵀ F) ∈ R^{m + n_force},

    with the Markov parameters ``Y_j`` of the *full-order* stepper (accurate generalised-α
    with ZOH, or backward Euler): ``Y_j`` are the outputs ``[C_m; C_t; W_rᵀ]`` of the sampled
    state ``j`` periods after a unit input held over the first period. They are computed
    once (one simulation with ``m + n_force`` columns, which share every solve) until the
    energy ``½vᵀMv + ½qᵀKq`` of every column has fallen below ``tol²`` times its largest
    value: the responses are then truncated at ``J`` periods, an output error of the order of
    ``tol`` times the peak response per unit input (:attr:`tail`). This is not a reduction:
    every mode of the full model is in ``Y_j`` (nothing is projected), and one period costs a
    product with a (p, J (m + n_force)) matrix instead of ``substeps`` sparse solves.

    When the runs are known in advance, the responses are needed only over them: a run of
    ``T`` periods uses ``Y_1 … Y_T``, and a load that starts at period ``k₀`` uses its
    column's ``Y_j`` up to ``j = T − k₀`` only. :meth:`from_plant` then stops at those
    horizons (no truncation error inside them) and the plant refuses a run beyond them.

    Build it with :meth:`from_plant`. The state is the history of the inputs, most recent
    first, (J, m + n_force).
    """

    def __init__(self, markov: np.ndarray, C_m, C_t, m: int, n_force: int, h: float,
                 kind: str, tail: float, force_basis: np.ndarray | None = None,
                 horizon: int | None = None, load_horizon: int | None = None) -> None:
        self.C_m, self.C_t = sp.csr_matrix(C_m), sp.csr_matrix(C_t)
        p_m, p_t = self.C_m.shape[0], self.C_t.shape[0]
        self.markov = np.asarray(markov, float)  # (J, p, n_in)
        J, p, n_in = self.markov.shape
        self._flat = np.ascontiguousarray(self.markov.transpose(1, 0, 2).reshape(p, J * n_in))
        self.p_m, self.p_t, self.m, self.n_force = int(p_m), int(p_t), int(m), int(n_force)
        self.r = p - p_m - p_t
        self.h = float(h)
        self.kind = kind
        self.tail = float(tail)
        self.force_basis = (np.eye(3)[:, :self.n_force] if force_basis is None
                            else np.asarray(force_basis, float).reshape(3, -1))
        if self.force_basis.shape[1] != self.n_force:
            raise InputError(f"force_basis has {self.force_basis.shape[1]} columns, the impulse "
                             f"responses {self.n_force} load inputs")
        self.horizon = None if horizon is None else int(horizon)
        self.load_horizon = None if load_horizon is None else int(load_horizon)

    def check_run(self, T: int, forces: np.ndarray) -> None:
        """Refuse (InputError) a run the sampled responses do not cover (class notes).

        Parameters
        ----------
        T : int
            Periods of the run.
        forces : (T, 3) float, N
            The external force at each period.
        """
        if self.horizon is not None and T > self.horizon:
            raise InputError(f"impulse-response plant: a run of {T} periods is longer than the "
                             f"{self.horizon} its responses were sampled for")
        k0 = first_load_period(forces)
        if k0 is not None and self.load_horizon is not None and T - k0 > self.load_horizon:
            raise InputError(f"impulse-response plant: the load acts {T - k0} periods before "
                             f"the run ends, its responses were sampled for {self.load_horizon}")

    @property
    def periods(self) -> int:
        """``J``: periods of impulse response kept."""
        return self.markov.shape[0]

    @classmethod
    def from_plant(cls, plant: FullOrderPlant, *, tol: float = None, max_periods: int = None,
                   start: ImpulsePrefix | None = None, horizon: int | None = None,
                   load_horizon: int | None = None,
                   progress: Callable[[str, float], None] | None = None) -> "ImpulseResponsePlant":
        """Sample the impulse responses of a :class:`FullOrderPlant` (class notes).

        Parameters
        ----------
        plant : FullOrderPlant
        tol : float
            Truncation: stop when ``sqrt(E_J / max_j E_j) ≤ tol`` for every input column
            still sampled (default :data:`IMPULSE_TOL`).
        max_periods : int
            Refuse (NumericalError) a plant whose response has not decayed by then (default
            :data:`IMPULSE_MAX_PERIODS`).
        start : ImpulsePrefix or None
            The cable columns' response over their first ``J₀`` periods, as stage ``bound``
            computed it on the same accurate plant (same model, basis ``W_r``, ``substeps``
            and ``ρ∞``). Those periods are read from it, not recomputed: only the load
            columns are stepped until ``J₀``, then every column from the prefix's final
            state. The result is the same as without it, to rounding (the columns of a
            linear plant do not interact). None: every column from rest.
        horizon : int or None
            The longest run the plant will be used for, periods: no response is sampled
            beyond it (None: until the decay).
        load_horizon : int or None
            The most periods between a load's first nonzero sample and the end of its run:
            the load columns are sampled that far only (None: as the cables).
        progress : callable or None

        Returns
        -------
        ImpulseResponsePlant
        """
        from ..errors import NumericalError

        tol = IMPULSE_TOL if tol is None else float(tol)
        max_periods = IMPULSE_MAX_PERIODS if max_periods is None else int(max_periods)
        if not 0.0 < tol < 1.0:
            raise InputError(f"impulse-response tolerance must lie in (0, 1), got {tol}")
        for name, value in (("horizon", horizon), ("load_horizon", load_horizon)):
            if value is not None and (isinstance(value, bool) or int(value) != value or value < 0):
                raise InputError(f"impulse-response {name} must be an integer ≥ 0, got {value!r}")
        if plant.M is None or plant.K is None:
            raise InputError("the impulse-response plant needs the plant's M and K (energy)")
        n, m, n_in = plant.n, plant.m, plant.m + plant.n_force
        W = plant.W
        p = plant.p_m + plant.p_t + (0 if W is None else W.shape[1])
        accurate = plant.kind == "accurate"
        if start is not None:
            _check_prefix(start, plant, p)
        J0 = 0 if start is None else start.periods
        # the last period each column is sampled for
        last = np.full(n_in, max_periods if horizon is None else min(int(horizon), max_periods))
        if load_horizon is not None:
            last[m:] = np.minimum(last[m:], int(load_horizon))
        # the columns being stepped: all from rest, or the load columns until the prefix ends
        cols = np.arange(n_in) if start is None else np.arange(m, n_in)
        state = _rest_state(plant, cols.size)
        markov = []
        e_max = np.zeros(n_in)
        eye = np.eye(n_in)
        ratio, decayed = 1.0, False
        for j in range(1, int(last.max(initial=0)) + 1):
            if j == J0 + 1 and start is not None:  # join the cable columns where bound left them
                state = _join_states(start.state, state)
                cols = np.concatenate([np.arange(m), cols])
            keep = last[cols] >= j
            if not keep.all():  # columns past their horizon are no longer needed
                state, cols = _select_columns(state, keep, accurate), cols[keep]
            y = np.zeros((p, n_in))
            energy = np.zeros(n_in)
            if cols.size:
                U = eye[:, cols] if j == 1 else np.zeros((n_in, cols.size))
                state = plant.stepper.step(state, U)
                v, q = (state.v, state.q) if accurate else (state[:n], state[n:])
                y[:, cols] = _impulse_rows(plant, v, q)
                energy[cols] = mechanical_energy(plant.M, plant.K, v, q)
            if j <= J0:
                y[:, :m] = start.markov[j - 1]
                energy[:m] = start.energy[j - 1]
            markov.append(y)
            e_max = np.maximum(e_max, energy)
            live = last >= j
            ratio = float(np.sqrt(np.max(energy[live] / np.maximum(e_max[live], np.finfo(float).tiny))))
            if progress is not None and j % PROGRESS_EVERY == 0:
                progress(f"impulse response, energy ratio {ratio:.1e}", min(1.0, np.log(ratio) / np.log(tol)))
            if ratio <= tol:
                decayed = True
                break
        if not decayed and (horizon is None or int(horizon) > max_periods):
            raise NumericalError(
                f"impulse response of the {plant.kind} plant has not decayed to {tol:g} in "
                f"{max_periods} periods ({max_periods * plant.h:g} s; energy ratio {ratio:.2e}): "
                "is the plant undamped? Raise max_periods or simulate with the stepped plant")
        Y = np.stack(markov) if markov else np.zeros((0, p, n_in))
        # cut by the decay: the tail's output error; cut by the horizons: none within them
        tail = ratio * float(np.abs(Y).max()) if decayed and Y.size else 0.0
        return cls(Y, plant.C_m, plant.C_t, plant.m, plant.n_force, plant.h, plant.kind, tail,
                   force_basis=plant.force_basis, horizon=horizon, load_horizon=load_horizon)

    def initial(self) -> np.ndarray:
        """Rest: no past input."""
        return np.zeros(self.markov.shape[::2])

    def step(self, state: np.ndarray, u: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        """Push ``(u, F)`` onto the input history."""
        new = np.empty_like(state)
        new[1:] = state[:-1]
        new[0, :self.m] = u
        new[0, self.m:] = force_coordinates(self.force_basis, force, "plant step")
        return new

    def _all(self, state: np.ndarray) -> np.ndarray:
        return self._flat @ state.reshape(-1)

    def outputs(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y_m, y_t)`` by the convolution."""
        y = self._all(state)
        return y[:self.p_m], y[self.p_m:self.p_m + self.p_t]

    def reduced_state(self, state: np.ndarray) -> np.ndarray | None:
        """``W_rᵀ x`` by the convolution, or None when the plant had no basis."""
        if self.r == 0:
            return None
        return self._all(state)[self.p_m + self.p_t:]


def _check_prefix(start: ImpulsePrefix, plant: FullOrderPlant, p: int) -> None:
    """Refuse (InputError) a prefix that cannot be the cable columns of ``plant``."""
    if plant.kind != "accurate":
        raise InputError("an impulse-response prefix continues the accurate plant only, "
                         f"not the {plant.kind} plant")
    stepper = plant.stepper
    if (start.substeps, start.rho_inf) != (stepper.substeps, stepper.rho_inf):
        raise InputError(
            f"the impulse-response prefix was computed with {start.substeps} substeps and ρ∞ = "
            f"{start.rho_inf:g}, the plant has {stepper.substeps} and {stepper.rho_inf:g}")
    if start.m != plant.m or start.markov.shape[1] != p:
        raise InputError(
            f"the impulse-response prefix has {start.m} inputs and {start.markov.shape[1]} output rows, "
            f"the plant {plant.m} cables and {p} rows [C_m; C_t; W_rᵀ]")
    if start.state.v.shape[0] != plant.n:
        raise InputError(f"the impulse-response prefix's state has {start.state.v.shape[0]} DOFs, "
                         f"the plant {plant.n}")


def _rest_state(plant: FullOrderPlant, k: int):
    """Rest for ``k`` columns in the plant's own state type."""
    if plant.kind == "accurate":
        return plant.stepper.zero_state(k)
    return np.zeros((2 * plant.n, k))


def _impulse_rows(plant: FullOrderPlant, v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``[C_m q; C_t q; W_rᵀ x]`` of sampled states (the rows of the Markov parameters)."""
    n = plant.n
    out = [np.asarray(plant.C_m @ q), np.asarray(plant.C_t @ q)]
    if plant.W is not None:
        out.append(plant.W[:n].T @ v + plant.W[n:].T @ q)
    return np.vstack(out)


def _select_columns(state, keep: np.ndarray, accurate: bool):
    """The columns ``keep`` (a boolean mask) of a plant state."""
    if accurate:
        return PlantState(*(np.asfortranarray(a[:, keep]) for a in (state.v, state.q, state.a_free)))
    return state[:, keep]


def _join_states(first: PlantState, second: PlantState) -> PlantState:
    """The columns of ``first`` then ``second``, Fortran-ordered as the plant keeps them."""
    return PlantState(*(np.asfortranarray(np.hstack([a, b]))
                        for a, b in ((first.v, second.v), (first.q, second.q), (first.a_free, second.a_free))))


class ReducedPlant:
    """The reduced model as the plant: ``x_r⁺ = A_r x_r + B_r u + B_f F``, ``y = C_r x_r``.

    Parameters
    ----------
    reduced : ReducedModel
    force_input : (r, 3) float or None
        ``B_f``, the reduced input matrix of the external force (None: no force).
    """

    def __init__(self, reduced: ReducedModel, force_input: np.ndarray | None = None) -> None:
        self.reduced = reduced
        self.A, self.B = np.asarray(reduced.A, float), np.asarray(reduced.B, float)
        self.Cm, self.Ct = np.asarray(reduced.C_m, float), np.asarray(reduced.C_t, float)
        self.C_m, self.C_t = self.Cm, self.Ct
        self.h = float(reduced.h)
        self.m = self.B.shape[1]
        self.p_m, self.p_t = self.Cm.shape[0], self.Ct.shape[0]
        self.B_f = None if force_input is None else np.asarray(force_input, float)
        if self.B_f is not None and self.B_f.shape[0] != reduced.r:
            raise InputError(f"force_input must have {reduced.r} rows, got {self.B_f.shape}")
        self.n_force = 0 if self.B_f is None else self.B_f.shape[1]
        self.force_basis = np.eye(3)[:, :self.n_force]

    def initial(self) -> np.ndarray:
        """Rest."""
        return np.zeros(self.A.shape[0])

    def step(self, state: np.ndarray, u: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        """``A_r x_r + B_r u (+ B_f F)``."""
        out = self.A @ state + self.B @ u
        if force is not None and np.any(force):
            if self.B_f is None:
                raise InputError("this reduced plant has no force input: pass force_input=")
            out = out + self.B_f @ force
        return out

    def outputs(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(C_m x_r, C_t x_r)``."""
        return self.Cm @ state, self.Ct @ state

    def reduced_state(self, state: np.ndarray) -> np.ndarray:
        """The state itself."""
        return state.copy()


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
    std = _vector(noise_std, plant.p_m, "noise_std")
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

