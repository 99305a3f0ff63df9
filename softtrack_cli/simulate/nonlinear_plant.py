"""The nonlinear full-order robot: corotational mechanics integrated by generalised-α (method.md §10).

Equations of motion on the free DOFs, ``u`` the displacements from rest
(:mod:`softtrack_cli.fem.corotational`) ::

    M ü + a_M M u̇ + a_K K_R u̇ + f(u) = H(u)ᵀ (λ0 + w_c) + f_g + L_f B_F c                  (64)

with the held inputs ``w = (w_c, c)``: the cable input ``w_c = λ − λ0`` (m,) N and the
coordinates ``c = B_Fᵀ F`` of an external force (as in
:class:`~softtrack_cli.simulate.loop_plants.FullOrderPlant`; the push is a dead load, its
direction does not turn with the body). The motion is measured from the equilibrium ``u0``
under ``λ0`` and gravity (:func:`~softtrack_cli.fem.corotational.solve_equilibrium`): the
sampled state is ``x = (v, q)`` with ``q = u − u0``, as the linear model's (48), so at
``w = 0`` nothing moves, and for small motions this plant is the linear accurate plant of
the tangent model at ``u0`` (:func:`~softtrack_cli.fem.corotational.linearised_model`) with
the filtered input jump.

Integration. The generalised-α method of :class:`~softtrack_cli.model.plant.AccuratePlant`
(Chung and Hulbert, coefficients from
:func:`~softtrack_cli.model.plant.generalized_alpha_parameters`), the residual of (64)
evaluated at the α-weighted state ::

    r(a_{n+1}) = M (a_{n+1−α_m} + a_M v_{n+1−α_f}) + f(u_{n+1−α_f}) + a_K K_R(R_n) v_{n+1−α_f}
                 − H(u_{n+1−α_f})ᵀ λ − f_g − L_f B_F c = 0,

``u_{n+1}, v_{n+1}`` the Newmark updates of ``a_{n+1}``; for a linear body it is the linear
plant's substep. The stiffness part of the damping uses the element rotations ``R_n`` of the
last residual evaluation before the substep (SOFA, too, builds its damping once per step
from the state at its start): within a substep it is then linear in the velocity. With the
rotations of the current iterate, its derivative ``a_K ∂K_R/∂u [v]`` (large in the stiff,
overdamped modes at the cable ends, where velocities are large) is missing from any
symmetric iteration matrix, and Newton's iteration stalled on the trunk.

The input jump. At a period boundary the algorithmic acceleration jumps as in the linear
plant with its *filtered* jump (:mod:`softtrack_cli.model.plant`, module notes):
``a += (1 − α_m) Q S₀⁻¹ Qᵀ (H(u)ᵀ Δw_c + L_f B_F Δc)``, ``S₀`` the substep matrix at the
equilibrium and ``Q`` the rotations of the nodes since then (below): a function of the state
alone, not of the solver's history. The exact jump ``M⁻¹(…)`` drives the stiff modes at the
cable ends to strains of 100 % and more within a substep (the trunk, 5 substeps), where
Newton's iteration fails.

Newton (modified). Each substep:

1. the linear predictor: the force linearised about the last residual evaluation (the
   *anchor*: its α-state, force and rotations) with the iteration matrix's ``K̃`` and ``D̃``,
   solved exactly with that matrix (one solve; exact for a linear body);
2. Newton corrections on the residual with the same matrix ``S`` until the displacement of
   a correction ``‖βΔt² δa‖_∞`` is below ``tol = NEWTON_RTOL · max‖u − u0‖_∞ + NEWTON_ATOL · L``
   (``L`` the body's size): at least one. Not the usual ``θ/(1 − θ)‖δ‖`` estimate: the ratio
   ``θ`` of successive corrections alternates here (the stiff and the soft modes exchange the
   error from one correction to the next), so it does not bound what is left.

The matrix ``S = (1 − α_m) M + (1 − α_f)γΔt D̃ + (1 − α_f)βΔt² K̃`` (``K̃`` the consistent
static tangent, ``D̃ = a_M M + a_K K_R``, at a state ``ũ``: :meth:`CorotationalStepper.
_new_matrix`) is reused, *warped* by the nodes' rotations since ``ũ``: solves are
``Q S⁻¹ Qᵀ`` with ``Q`` the block-diagonal rotations of the nodes since ``ũ``, taken at the
anchor for the predictor and at the substep's first iterate for its corrections (a warp
that lagged a substep behind turned a freshly built matrix back by the substep's rotation:
on a corner step of bound, 0.1 rad at the tip, which doubled the corrections), nodal rotations
(:meth:`~softtrack_cli.fem.corotational.CorotationalElasticity.nodal_rotations`), which for a
body turning as a whole is exact (the mass is isotropic per node) and on the trunk removes
88 % of the drift of ``K_R``. It is refactorised (at the state of a residual evaluation)

- after substeps whose predictor erred by more than ``PREDICTOR_REFACTOR`` of its step, once
  they have cost ``REFACTOR_BUDGET`` corrections beyond one each, for a column that has a
  matrix of its own (columns that share one, several trajectories
  integrated together, keep sharing it: each of its solves serves all of them, and the
  warping keeps it good: 3.0 solves per substep without these refactorisations on the
  trunk's beyond-workspace scenario, 2.3 with them);
- within a substep when two successive corrections contract by less than
  ``THETA_REFACTOR``, or after ``NEWTON_MAX_ITER`` corrections.

With the damping's rotations frozen over a substep, the residual is the gradient of the
substep's potential ``Ψ(a) = ½(1 − α_m) aᵀMa + (Mā + Dv̄)ᵀa + ½c_γ aᵀDa + Φ(u_α(a))/c_β``
(``Φ = W + Σλℓ − f_extᵀu``, the bars the parts of the α-states that do not depend on ``a``).
A step that goes past the minimum of ``Ψ`` along it (``r(a + δ)·δ > ½ |r(a)·δ|``, free with the
next residual) or inverts an element is cut back to the secant estimate of that minimum
(``LINE_SEARCH_*``). A substep that still does not converge with a fresh matrix is integrated
again as two halves, for that trajectory alone, down to ``1/2^MAX_SUBDIVISIONS`` of a
substep (a violent input step is a strongly nonlinear local problem at the cable ends, as a
static load that needs continuation); beyond, the plant raises :class:`NewtonFailure`
(exit 3), naming the time, the residual and the element farthest from its rest shape. At
the equilibrium ``S`` is the linear plant's ``S_α`` of the tangent model.

Columns (several trajectories) are integrated together, the elements of all of them in one
vectorised pass; each column keeps its own matrix once it has needed a refactorisation
(until then they share the one at ``u0``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np
import scipy.sparse as sp

from ..errors import InputError, NumericalError, ParameterError
from ..fem.corotational import (
    CorotationalBody,
    ElementState,
    Equilibrium,
    output_combinations,
    solve_equilibrium,
)
from ..fem.types import MechanicalModel, as_columns
from ..linsolve import Factor, factorize
from ..model.plant import DEFAULT_RHO_INF, control_period, generalized_alpha_parameters, input_columns, sampled_states

#: Default substeps per control period of the nonlinear plant (module notes of
#: :mod:`softtrack_cli.model.plant` for the linear plant's 20). Measured on the trunk
#: (bench/bench_nonlinear.py): see method.md §10 for the accuracy against 20 substeps.
DEFAULT_NONLINEAR_SUBSTEPS: int = 5

#: Newton tolerance on the displacement of the last correction, relative to the motion
#: ``max‖u − u0‖_∞``. Measured on the trunk (bench/bench_nonlinear.py, a 5 mm point to
#: point at 5 substeps): the Newton error of the run is 5e-4 mm, a tenth of the
#: integrator's own (5.4e-3 mm against 40 substeps), at 2.4 solves per substep; 1e-4 gives
#: 1.1e-2 mm. Not much lower either: modified Newton couples the stiffest modes (ωΔt ~ 10²)
#: to the soft ones through the drift of the tangent, which leaves an iteration floor at
#: ~1e-6 of the motion.
NEWTON_RTOL: float = 3e-5

#: A contraction rate is measured only on corrections larger than this many tolerances:
#: below, successive corrections are dominated by that floor and their ratio says nothing
#: about the matrix.
NEWTON_FLOOR: float = 10.0

#: Absolute Newton tolerance, as a fraction of the body's size: the rounding level of the
#: equilibrium (its static residual is ~1e-12 of the loads), so that a body at rest does
#: not iterate on noise.
NEWTON_ATOL: float = 1e-13

#: Refactorise at once (within a substep) when two successive Newton corrections contract
#: by less than this: the iteration is then too slow to finish with the old matrix.
THETA_REFACTOR: float = 0.5

#: Refactorise after a substep whose linear predictor erred by more than this fraction of its
#: step (the ratio of the first Newton correction to the predictor's): a stale matrix makes
#: every substep iterate more. Measured on the trunk (the same run as NEWTON_RTOL): 0.02
#: gives 2.4 solves per substep and a refactorisation every 15 periods; never refactorising,
#: 3.4 solves; 0.005, 2.2 solves and one every 4 periods.
PREDICTOR_REFACTOR: float = 0.02

#: Line search: a step is cut back when the directional derivative of the substep's potential
#: at its end, ``r(a + δ)·δ``, exceeds this fraction of its magnitude at the start (the step
#: went well past the minimum along it; for modified Newton with a good matrix the ratio is
#: the small contraction rate, so ordinary steps are never cut).
LINE_SEARCH_TRIGGER: float = 0.5

#: Line search: at most this many cuts of one step, each to at least this fraction of it.
LINE_SEARCH_MAX: int = 6
LINE_SEARCH_MIN: float = 0.1

#: A substep whose Newton iteration fails is integrated again as two halves, at most this
#: many times nested (down to h / (substeps · 2^4)): a violent input step (a cable from 0.1
#: to 1.5 N at once on the trunk) is a strongly nonlinear local problem at the cable's end
#: in one substep, and a shorter step moves the overdamped local modes less.
MAX_SUBDIVISIONS: int = 4

#: A column's matrix is refactorised once the substeps with a poor predictor have cost this
#: many corrections beyond one each since it was built. Measured on the trunk: 5 keeps the
#: 5 mm point to point's Newton error at 5e-4 mm (2.5 solves per substep) and halves the
#: refactorisations of a corner step of bound (54 against 97 over 20 periods, for the same
#: 480 corrections); 20 lets the matrices age: 2.1e-3 mm and 2.7 solves per substep.
REFACTOR_BUDGET: int = 5

#: Iterations per substep before the matrix is refactorised (and, with a fresh matrix,
#: before the substep fails).
NEWTON_MAX_ITER: int = 12

#: Progress is reported every this many control periods.
PROGRESS_EVERY: int = 25


class NewtonFailure(NumericalError):
    """Newton's iteration of a substep did not converge, even with a fresh matrix (exit 3).

    Attributes
    ----------
    time : float, s
        Time at the start of the failing substep.
    residual : float
        ``‖r‖ / ‖load‖`` of the last iterate.
    element : int
        The element farthest from its rest shape (smallest ``det F`` if one is inverted,
        else the largest strain).
    column : int
        The trajectory (column) that failed.
    """

    def __init__(self, time: float, residual: float, element: int, column: int, detail: str) -> None:
        self.detail = detail
        super().__init__(
            f"nonlinear plant: Newton's iteration did not converge at t = {time:.4f} s (trajectory "
            f"{column}; relative residual {residual:.3e}); worst element {element}: {detail}")
        self.time = float(time)
        self.residual = float(residual)
        self.element = int(element)
        self.column = int(column)


@dataclass(frozen=True, eq=False)
class NonlinearState:
    """Internal state of :class:`CorotationalStepper` for ``k`` trajectories (columns).

    Attributes
    ----------
    u : (n, k) float, m
        Displacements from rest (not from the equilibrium).
    v : (n, k) float, m/s
    a : (n, k) float, m/s²
        Algorithmic acceleration of the generalised-α method, for the held input ``w``.
    w : (m_in, k) float
        The input held over the last period (cables N, then load coordinates N).
    t : float, s
        Time.
    matrices : tuple or None
        Solver memory, not physics: the factorised iteration matrix each column uses (None:
        the one at ``u0`` for all).
    anchor : tuple or None
        Solver memory: the last residual evaluation ``(u*, v*, g*, w*, R*)``: the α-state,
        the force ``g = f(u) + a_K K_R v + a_M M v − f_ext(u, w)`` there, the input, and the
        element rotations (3, 3, E, k) there (the linear predictor is built about it; the
        next substep's damping uses ``R*``). None: the equilibrium at rest.
    theta : (k,) float or None
        Solver memory: each column's last measured contraction rate.
    """

    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    w: np.ndarray
    t: float = 0.0
    matrices: tuple | None = field(default=None, repr=False)
    theta: np.ndarray | None = field(default=None, repr=False)
    anchor: tuple | None = field(default=None, repr=False)

    @property
    def k(self) -> int:
        """Trajectories."""
        return self.u.shape[1]


@dataclass
class StepperStats:
    """Counts of the work done (for benchmarks and reports).

    Attributes
    ----------
    substeps : int
        Column-substeps integrated.
    iterations : int
        Newton iterations (residual evaluations and solves), summed over columns.
    refactorisations : int
    max_iterations : int
        Most iterations a substep needed.
    max_inverted : int
        Most inverted elements seen in one residual evaluation.
    max_theta : float
        Largest contraction rate measured.
    line_searches : int
        Steps cut back by the line search.
    subdivisions : int
        Substeps integrated again as two halves.
    """

    substeps: int = 0
    iterations: int = 0
    refactorisations: int = 0
    max_iterations: int = 0
    max_inverted: int = 0
    max_theta: float = 0.0
    line_searches: int = 0
    subdivisions: int = 0

    def as_dict(self) -> dict:
        """Plain values."""
        return dict(self.__dict__)


def _select_element_state(state, columns):
    """The columns ``columns`` of an element state."""
    idx = np.asarray(columns, dtype=int)
    return ElementState(F=state.F[:, :, :, idx], R=state.R[:, :, :, idx], det=state.det[:, idx])


def _rotate(x: np.ndarray, Q: np.ndarray, transpose: bool = False) -> np.ndarray:
    """Rotate each node's 3-vector of ``x`` (3 N, k) by ``Q`` (3, 3, N, k) (or ``Qᵀ``)."""
    X = x.reshape(-1, 3, x.shape[1])
    spec = "jink,njk->nik" if transpose else "ijnk,njk->nik"
    return np.einsum(spec, Q, X).reshape(x.shape)


class _Matrix:
    """One factorised iteration matrix ``S``, the stiffness ``K̃`` and damping ``D̃`` it was
    built from (``S = (1−α_m) M + (1−α_f)γΔt D̃ + (1−α_f)βΔt² K̃``), the state ``u`` and the
    nodal rotations there (3, 3, N_free), which its warping is measured from."""

    __slots__ = ("factor", "K", "D", "u", "nodal", "dt", "extra")

    def __init__(self, factor: Factor, K: sp.csr_matrix, D: sp.csr_matrix, u: np.ndarray,
                 nodal: np.ndarray, dt: float) -> None:
        self.factor = factor
        self.K = K
        self.D = D
        self.u = u
        self.nodal = nodal
        self.dt = dt
        self.extra = 0  # corrections beyond one per substep spent with it after poor predictions


class CorotationalStepper:
    """Generalised-α integration of the corotational robot (64) for ``k`` trajectories.

    Parameters
    ----------
    body : CorotationalBody
        Elasticity, cables, weight.
    M : (n, n) sparse, kg
        The model's mass (consistent or lumped).
    rayleigh : (a_M, a_K), (1/s, s)
        ``D(u) = a_M M + a_K K_R(u)`` (module notes of :mod:`softtrack_cli.fem.corotational`).
    pretension : (m,) float, N
        ``λ0``; the cable input is ``λ − λ0``.
    h : float, s
        Control period.
    substeps : int ≥ 1
    rho_inf : float in [0, 1]
    load : (n, q) sparse or None
        Columns ``L_f B_F`` of the external-force inputs (after the m cable inputs).
    equilibrium : Equilibrium or None
        ``u0``; None: solved here (:func:`~softtrack_cli.fem.corotational.solve_equilibrium`).
    backend : str
        Sparse factorisation backend.
    """

    def __init__(self, body: CorotationalBody, M: sp.spmatrix, rayleigh: tuple[float, float],
                 pretension: np.ndarray, h: float, *, substeps: int = DEFAULT_NONLINEAR_SUBSTEPS,
                 rho_inf: float = DEFAULT_RHO_INF, load: sp.spmatrix | None = None,
                 equilibrium: Equilibrium | None = None, backend: str = "auto") -> None:
        n = body.n
        self.body = body
        self.M = sp.csr_matrix(M, dtype=float)
        if self.M.shape != (n, n):
            raise InputError(f"nonlinear plant: M has shape {self.M.shape}, the body has n = {n} DOFs")
        self.h, self.substeps = control_period(h, substeps)
        self.rho_inf = float(rho_inf)
        self.alpha_m, self.alpha_f, self.gamma, self.beta = generalized_alpha_parameters(rho_inf)
        self.dt = self.h / self.substeps
        self.a_M, self.a_K = float(rayleigh[0]), float(rayleigh[1])
        if self.a_M < 0 or self.a_K < 0:
            raise ParameterError("rayleigh", f"Rayleigh coefficients must be ≥ 0, got {rayleigh}")
        self.pretension = np.asarray(pretension, dtype=float).reshape(-1)
        if self.pretension.size != body.m:
            raise InputError(f"nonlinear plant: {self.pretension.size} pretensions for {body.m} cables")
        self.load = None if load is None else sp.csr_matrix(load, dtype=float)
        if self.load is not None and self.load.shape[0] != n:
            raise InputError(f"nonlinear plant: the load matrix has {self.load.shape[0]} rows, n = {n}")
        self.n_load = 0 if self.load is None else self.load.shape[1]
        self.backend = backend
        am, af, g, b, dt = self.alpha_m, self.alpha_f, self.gamma, self.beta, self.dt
        self.c_M = (1.0 - am) + (1.0 - af) * g * dt * self.a_M
        self.c_K = (1.0 - af) * b * dt * dt + (1.0 - af) * g * dt * self.a_K
        self.equilibrium = equilibrium if equilibrium is not None else solve_equilibrium(
            body, self.pretension, backend=backend)
        self.u0 = np.asarray(self.equilibrium.u, dtype=float).reshape(n)
        self.body_size = float(body.size)
        self._M_factor: Factor | None = None  # factorised when a state needs a consistent a
        self._shared = self._new_matrix(self.u0)
        g0, _, state0 = self._balance(self.u0[:, None], np.zeros((n, 1)), np.zeros((n, 1)),
                                      np.zeros((self.m, 1)))
        self._g0, self._R0 = g0[:, 0], state0.R
        self.stats = StepperStats()

    # -- sizes ----------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Free DOFs."""
        return self.body.n

    @property
    def nx(self) -> int:
        """``2n``: the sampled state ``x = (v, q)``."""
        return 2 * self.n

    @property
    def m(self) -> int:
        """Inputs: cables, then load coordinates."""
        return self.body.m + self.n_load

    # -- the iteration matrix -------------------------------------------------------------
    def _new_matrix(self, u: np.ndarray, state=None, column: int = 0, tension: np.ndarray | None = None,
                    dt: float | None = None) -> _Matrix:
        """The iteration matrix at ``u``, factorised (module notes).

        ``K̃ = K_T(u) + Σ λ_i ∂²ℓ_i/∂u²`` (the static tangent), ``D̃ = a_M M + a_K K_R(u)``,
        ``S = (1 − α_m) M + c_γ D̃ + c_β K̃`` with ``c_γ = (1 − α_f) γ Δt``,
        ``c_β = (1 − α_f) β Δt²``: the Jacobian of the substep residual at rest velocity
        (at rest, the linear plant's ``S_α``). Where ``S`` is not positive definite (a body
        near buckling), ``K_R`` replaces ``K_T`` in ``K̃``.
        """
        el = self.body.elasticity
        if state is None:
            state, column = el.element_state(u), 0
        lam = self.pretension if tension is None else tension
        blocks_T, blocks_R = el.tangent_blocks(state, column, with_rotated=True)
        K_R = el.assemble(blocks_R)
        cable = self.body.cables.stiffness(u, lam)
        K_T = el.assemble(blocks_T) + cable
        K_T = sp.csr_matrix(0.5 * (K_T + K_T.T))
        D = sp.csr_matrix(self.a_M * self.M + self.a_K * K_R)
        dt = self.dt if dt is None else dt
        c_b = (1.0 - self.alpha_f) * self.beta * dt ** 2
        c_g = (1.0 - self.alpha_f) * self.gamma * dt
        base = (1.0 - self.alpha_m) * self.M + c_g * D
        try:
            factor = factorize(sp.csc_matrix(base + c_b * K_T), spd=True, backend=self.backend)
            K = K_T
        except NumericalError:
            K = sp.csr_matrix(K_R + cable)
            factor = factorize(sp.csc_matrix(base + c_b * K), spd=True, backend=self.backend)
        nodal = el.nodal_rotations(state.R[:, :, :, column:column + 1])[:, :, :, 0]
        return _Matrix(factor, K, D, np.array(u, copy=True), nodal, dt)

    # -- states ---------------------------------------------------------------------------
    def rest_state(self, k: int = 1) -> NonlinearState:
        """The equilibrium ``u0`` at rest, ``k`` columns, zero input."""
        k = int(k)
        return NonlinearState(u=np.repeat(self.u0[:, None], k, axis=1), v=np.zeros((self.n, k)),
                              a=np.zeros((self.n, k)), w=np.zeros((self.m, k)))

    def initial_state(self, x0: np.ndarray) -> NonlinearState:
        """A state from a sampled ``x0 = (v, q)`` (about ``u0``), zero input, consistent ``a``.

        ``a = −M⁻¹ r`` with the residual of (64) at ``(u0 + q, v)`` (zero for the rest state).
        """
        X = as_columns(x0, self.nx, "x0")
        n, k = self.n, X.shape[1]
        if not np.any(X):
            return self.rest_state(k)
        v, u = X[:n].copy(), self.u0[:, None] + X[n:]
        w = np.zeros((self.m, k))
        g, _, estate = self._balance(u, v, np.zeros((n, k)), w)
        if self._M_factor is None:
            self._M_factor = factorize(sp.csc_matrix(self.M), spd=True, backend=self.backend)
        a = -np.asarray(self._M_factor.solve(g)).reshape(n, k)
        return NonlinearState(u=u, v=v, a=a, w=w, anchor=(u.copy(), v.copy(), g, w.copy(), estate.R))

    def sample(self, state: NonlinearState) -> np.ndarray:
        """``x = (v, u − u0)``, (2n, k)."""
        return np.vstack([state.v, state.u - self.u0[:, None]])

    # -- forces ---------------------------------------------------------------------------
    def _external(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``H(u)ᵀ(λ0 + w_c) + f_g + L_f c``, (n, k)."""
        m = self.body.m
        f = self.body.cables.forces(u, self.pretension[:, None] + w[:m]) + self.body.weight[:, None]
        if self.n_load:
            f = f + self.load @ w[m:]
        return f

    def _balance(self, u: np.ndarray, v: np.ndarray, ma: np.ndarray, w: np.ndarray,
                 damping_rotations: np.ndarray | None = None):
        """Residual ``M(a + a_M v) + f(u) + a_K K_R v − f_ext`` and its scale, (n, k), (k,).

        ``K_R`` is built with ``damping_rotations`` (None: the rotations of ``u``).
        """
        f_int, state = self.body.elasticity.forces(u, v, self.a_K, damping_rotations=damping_rotations)
        f_ext = self._external(u, w)
        inertia = self.M @ (ma + self.a_M * v) if self.a_M else self.M @ ma
        r = inertia + f_int - f_ext
        scale = np.maximum(np.linalg.norm(f_ext, axis=0), np.linalg.norm(f_int, axis=0))
        return r, scale, state

    # -- time stepping --------------------------------------------------------------------
    def step(self, state: NonlinearState, W: np.ndarray) -> NonlinearState:
        """Advance every column by one control period ``h`` with the input ``W`` held.

        Parameters
        ----------
        state : NonlinearState
            ``k`` columns.
        W : (m_in,) or (m_in, k) float
            Cable inputs ``λ − λ0`` (N) then load coordinates (N).

        Returns
        -------
        NonlinearState

        Raises
        ------
        NewtonFailure
            A substep did not converge (module notes).
        """
        W = as_columns(W, self.m, "W")
        k = state.k
        if W.shape[1] != k:
            if W.shape[1] != 1:
                raise InputError(f"nonlinear plant step: the state has {k} columns, W has {W.shape[1]}")
            W = np.repeat(W, k, axis=1)
        u, v, a = state.u.copy(), state.v.copy(), state.a.copy()
        matrices = list(state.matrices) if state.matrices is not None else [self._shared] * k
        theta = np.zeros(k) if state.theta is None else np.array(state.theta, dtype=float).reshape(k)
        if state.anchor is not None:
            anchor = [np.array(x, dtype=float, copy=True) for x in state.anchor]
        else:  # the equilibrium: g* is the static residual there (rounding)
            anchor = [np.repeat(self.u0[:, None], k, axis=1), np.zeros((self.n, k)),
                      np.repeat(self._g0[:, None], k, axis=1), np.zeros((self.m, k)),
                      np.repeat(self._R0, k, axis=3)]
        dW = W - state.w
        if np.any(dW):  # the filtered acceleration jump of the new held input (module notes)
            m = self.body.m
            df = np.zeros((self.n, k))
            if np.any(dW[:m]):
                df += self.body.cables.forces(u, dW[:m])
            if self.n_load and np.any(dW[m:]):
                df += self.load @ dW[m:]
            # with the equilibrium's matrix S₀, warped by the nodes' rotations since u0: the
            # jump depends on the state only, not on when a column's matrix was rebuilt
            base = [self._shared] * k
            R_now = state.anchor[4] if state.anchor is not None else np.repeat(self._R0, k, axis=3)
            a -= (1.0 - self.alpha_m) * self._solve(base, np.arange(k), df, self._warps(base, R_now))
        t = state.t
        shorter: dict[tuple[int, float], _Matrix] = {}  # matrices of subdivided steps, this period
        for i in range(self.substeps):
            self._advance(u, v, a, W, matrices, theta, anchor, t, self.dt, np.arange(k), 0, shorter)
            t += self.dt
        return NonlinearState(u=u, v=v, a=a, w=W.copy(), t=state.t + self.h,
                              matrices=tuple(matrices), theta=theta, anchor=tuple(anchor))

    def _advance(self, u, v, a, W, matrices, theta, anchor, t, dt, cols, depth, shorter) -> None:
        """Advance the columns ``cols`` by ``dt`` in place, subdividing for a column whose
        Newton iteration fails (module notes): that column alone is integrated again with two
        steps of ``dt / 2`` (recursively, at most ``MAX_SUBDIVISIONS`` times): how a column is
        integrated does not depend on which others share its batch (its Newton iterations
        do, within the tolerance: a shared matrix is not refactorised). ``shorter`` keeps the
        matrices built for the shorter steps, per column and step, for the rest of the period.
        """
        sub = [u[:, cols], v[:, cols], a[:, cols]]
        mats = [matrices[c] for c in cols]
        th = theta[cols]
        anc = [anchor[0][:, cols], anchor[1][:, cols], anchor[2][:, cols], anchor[3][:, cols],
               anchor[4][:, :, :, cols]]
        if depth:  # a subdivided step: a matrix for this dt (built at the anchor's state)
            for i, c in enumerate(cols):
                key = (int(c), dt)
                if key not in shorter:
                    es = self.body.elasticity.element_state(anc[0][:, i])
                    shorter[key] = self._new_matrix(anc[0][:, i], es, 0, self.pretension + W[:self.body.m, c], dt)
                    self.stats.refactorisations += 1
                mats[i] = shorter[key]
        try:
            work = [x.copy() for x in sub]
            wanc = [x.copy() for x in anc]
            wmats, wth = list(mats), th.copy()
            self._substep(*work, W[:, cols], wmats, wth, wanc, t, dt)
        except NewtonFailure as exc:
            if depth >= MAX_SUBDIVISIONS:
                raise NewtonFailure(exc.time, exc.residual, exc.element, int(cols[exc.column]),
                                    exc.detail + f" (after {depth} halvings of the substep)") from None
            bad = exc.column
            if depth:  # its matrix for this dt failed: the halves build their own
                shorter.pop((int(cols[bad]), dt), None)
            good = np.delete(np.arange(cols.size), bad)
            if good.size:
                self._advance(u, v, a, W, matrices, theta, anchor, t, dt, cols[good], depth, shorter)
            c = cols[bad:bad + 1]
            self.stats.subdivisions += 1
            self._advance(u, v, a, W, matrices, theta, anchor, t, dt / 2, c, depth + 1, shorter)
            self._advance(u, v, a, W, matrices, theta, anchor, t + dt / 2, dt / 2, c, depth + 1, shorter)
            return
        u[:, cols], v[:, cols], a[:, cols] = work
        theta[cols] = wth
        for x, y in zip(anchor[:4], wanc[:4]):
            x[:, cols] = y
        anchor[4][:, :, :, cols] = wanc[4]
        for i, c in enumerate(cols):
            if wmats[i].dt == self.dt:
                matrices[c] = wmats[i]
            else:  # a matrix rebuilt within a shorter step stays with that step
                shorter[(int(c), dt)] = wmats[i]

    def _solve(self, matrices, cols, rhs, Q: np.ndarray) -> np.ndarray:
        """``−Q S⁻¹ Qᵀ rhs`` with each column's matrix and warp ``Q`` (3, 3, N_free, k_all)."""
        n = self.n
        out = np.empty_like(rhs)
        for idx in self._groups(matrices, cols):
            c = cols[idx]
            x = _rotate(rhs[:, idx], Q[:, :, :, c], transpose=True)
            y = np.asarray(matrices[c[0]].factor.solve(x)).reshape(n, len(idx))
            out[:, idx] = -_rotate(y, Q[:, :, :, c])
        return out

    def _warps(self, matrices, R: np.ndarray) -> np.ndarray:
        """``Q = R_node R_node,Sᵀ`` per node and column: the rotation of each node since its
        column's matrix was built, from element rotations ``R`` (3, 3, E, k)."""
        now = self.body.elasticity.nodal_rotations(R)
        Q = np.empty_like(now)
        for c, mat in enumerate(matrices):
            Q[:, :, :, c] = np.einsum("ikn,jkn->ijn", now[:, :, :, c], mat.nodal)
        return Q

    def _substep(self, u, v, a, W, matrices, theta, anchor, t, dt) -> None:
        """One generalised-α step ``dt`` of every column, in place (module notes).

        ``theta`` (k,): each column's last measured contraction rate (updated in place);
        ``anchor`` the last residual evaluation ``[u*, v*, g*, w*, R*]`` (updated in place).
        """
        am, af, g, b = self.alpha_m, self.alpha_f, self.gamma, self.beta
        n, k = u.shape
        m = self.body.m
        c_u, c_v = dt * dt * b, dt * g
        # the parts of u_{n+1}, v_{n+1} that do not depend on a_{n+1}
        u_pred = u + dt * v + (dt * dt * (0.5 - b)) * a
        v_pred = v + (dt * (1.0 - g)) * a

        def alpha_state(cols, an):
            u1 = u_pred[:, cols] + c_u * an
            ua = (1.0 - af) * u1 + af * u[:, cols]
            va = (1.0 - af) * (v_pred[:, cols] + c_v * an) + af * v[:, cols]
            ma = (1.0 - am) * an + am * a[:, cols]
            return u1, ua, va, ma

        # the linear predictor: the force linearised about the anchor with the (warped) K̃
        # and D̃ of each column's matrix, solved from a⁰ = a_n (exact for a linear body)
        cols = np.arange(k)
        _, ua, va, ma = alpha_state(cols, a)
        us, vs, gs, ws, Rd = anchor
        Rd = Rd.copy()  # the damping's rotations over this substep
        Q = self._warps(matrices, Rd)  # the nodes' rotations since each matrix was built
        r_lin = self.M @ ma + gs
        for idx in self._groups(matrices, cols):
            mat, Qc = matrices[idx[0]], Q[:, :, :, idx]
            du_t = _rotate(ua[:, idx] - us[:, idx], Qc, transpose=True)
            dv_t = _rotate(va[:, idx] - vs[:, idx], Qc, transpose=True)
            r_lin[:, idx] += _rotate(mat.K @ du_t + mat.D @ dv_t, Qc)
        dW = W - ws
        if np.any(dW[:m]):
            r_lin -= self.body.cables.forces(us, dW[:m])
        if self.n_load and np.any(dW[m:]):
            r_lin -= self.load @ dW[m:]
        delta = self._solve(matrices, cols, r_lin, Q)
        a_new = a + delta
        self.stats.iterations += k
        # the step just taken, for the line search: a before it, the step, φ'(0) = r·δ < 0
        # (r_lin for the predictor: the residual it linearises)
        base_a, step_d = a.copy(), delta
        phi0 = np.einsum("ij,ij->j", r_lin, delta)
        backtracks = np.zeros(k, dtype=int)
        warped = np.zeros(k, dtype=bool)  # the warp follows this substep's first iterate
        # Newton on the residual: at least one correction; an iterate is accepted when the
        # correction that produced it is below tol (its error is then a fraction of tol:
        # the ratio of successive corrections is not a reliable error estimate here, the
        # stiff and the soft modes exchange the error from one correction to the next)
        last = c_u * np.max(np.abs(delta), axis=0)  # the previous correction, for θ
        count = np.zeros(k, dtype=int)  # nonlinear corrections with the current matrix
        total = np.ones(k, dtype=int)
        fresh = np.zeros(k, dtype=bool)  # the matrix was rebuilt during this substep
        poor: dict[int, tuple] = {}  # columns whose predictor was poor, at its first evaluation
        owners: dict[int, int] = {}  # columns per matrix: a shared one serves all in one solve
        for mat in matrices:
            owners[id(mat)] = owners.get(id(mat), 0) + 1
        active = cols
        while active.size:
            cols = active
            u1, ua, va, ma = alpha_state(cols, a_new[:, cols])
            r, rscale, estate = self._balance(ua, va, ma, W[:, cols], Rd[:, :, :, cols])
            self.stats.max_inverted = max(self.stats.max_inverted, estate.n_inverted)
            # line search: a step that went past the minimum of the substep's potential along
            # it (φ'(1) = r·δ > LINE_SEARCH_TRIGGER |φ'(0)|) or inverted an element is cut back
            # to the secant estimate of that minimum and evaluated again (no solve)
            phi1 = np.einsum("ij,ij->j", r, step_d[:, cols])
            inverted = np.any(estate.det <= 0.0, axis=0)
            back = ((phi1 > LINE_SEARCH_TRIGGER * np.abs(phi0[cols])) | inverted) & (backtracks[cols] < LINE_SEARCH_MAX)
            if np.any(back):
                for j in np.flatnonzero(back):
                    c = cols[j]
                    slope0 = phi0[c]
                    s_cut = slope0 / (slope0 - phi1[j]) if phi1[j] > 0 and slope0 < 0 else 0.5
                    s_cut = float(np.clip(s_cut, LINE_SEARCH_MIN, 0.5 if inverted[j] else 0.9))
                    step_d[:, c] *= s_cut
                    phi0[c] *= s_cut
                    a_new[:, c] = base_a[:, c] + step_d[:, c]
                    backtracks[c] += 1
                    self.stats.line_searches += 1
                keep = ~back
                if not np.any(keep):
                    active = cols
                    continue
                # the columns that need no cut go on with this evaluation
                sel = np.flatnonzero(keep)
                cols, u1, ua, va, ma, r = cols[sel], u1[:, sel], ua[:, sel], va[:, sel], ma[:, sel], r[:, sel]
                rscale = rscale[sel]
                estate = _select_element_state(estate, sel)
                retry = [c for c in active if c not in set(cols.tolist())]
            else:
                retry = []
            anchor[0][:, cols], anchor[1][:, cols] = ua, va
            anchor[2][:, cols], anchor[3][:, cols] = r - self.M @ ma, W[:, cols]
            anchor[4][:, :, :, cols] = estate.R
            # the warp of each matrix to the rotations of this substep's first iterate (then
            # fixed: a warp that changed from one correction to the next would change the
            # iteration, and the stiff modes with it)
            first = np.flatnonzero(~warped[cols])
            if first.size:
                Q[:, :, :, cols[first]] = self._warps([matrices[c] for c in cols[first]], estate.R[:, :, :, first])
                warped[cols[first]] = True
            tol = NEWTON_RTOL * np.max(np.abs(u1 - self.u0[:, None]), axis=0) + NEWTON_ATOL * self.body_size
            delta = self._solve(matrices, cols, r, Q)
            base_a[:, cols] = a_new[:, cols]
            step_d[:, cols] = delta
            phi0[cols] = np.einsum("ij,ij->j", r, delta)
            backtracks[cols] = 0
            a_new[:, cols] += delta
            self.stats.iterations += cols.size
            total[cols] += 1
            step = c_u * np.max(np.abs(delta), axis=0)  # its displacement, m
            still = list(retry)
            for j, c in enumerate(cols):
                if not np.isfinite(step[j]):
                    self._fail(t, r[:, j], rscale[j], estate, j, c)
                count[c] += 1
                ratio = step[j] / last[c] if last[c] > NEWTON_FLOOR * tol[j] else np.nan
                last[c] = step[j]
                if np.isfinite(ratio):
                    theta[c] = ratio
                    self.stats.max_theta = max(self.stats.max_theta, float(ratio))
                    if count[c] == 1 and not fresh[c] and ratio > PREDICTOR_REFACTOR and owners[id(matrices[c])] == 1:
                        poor[c] = (ua[:, j].copy(), estate.R[:, :, :, j:j + 1].copy(), estate.F[:, :, :, j:j + 1].copy(),
                                   estate.det[:, j:j + 1].copy())
                if step[j] <= tol[j]:
                    continue  # converged: the error left is a fraction of this correction
                slow = np.isfinite(ratio) and ratio > THETA_REFACTOR
                if slow or count[c] >= NEWTON_MAX_ITER:
                    if fresh[c]:
                        if count[c] >= NEWTON_MAX_ITER or (np.isfinite(ratio) and ratio >= 1.0):
                            self._fail(t, r[:, j], rscale[j], estate, j, c)
                    else:
                        # refactorise at the state just evaluated and go on from there
                        matrices[c] = self._new_matrix(ua[:, j], _select_element_state(estate, [j]), 0,
                                                       self.pretension + W[:m, c], dt)
                        owners[id(matrices[c])] = 1
                        Q[:, :, :, c] = np.eye(3)[:, :, None]  # built at the iterate it corrects
                        self.stats.refactorisations += 1
                        fresh[c] = True
                        count[c] = 0
                        last[c] = np.nan
                still.append(c)
            active = np.asarray(sorted(still), dtype=int)
        # refactorise a column whose poor predictions have cost, since its matrix was built,
        # as many extra corrections as a refactorisation is worth (for the next substeps)
        for c, (uc, Rc, Fc, dc) in poor.items():
            mat = matrices[c]
            if fresh[c]:
                continue
            mat.extra += int(total[c]) - 2  # beyond the predictor and one correction
            if mat.extra >= REFACTOR_BUDGET:
                matrices[c] = self._new_matrix(uc, ElementState(F=Fc, R=Rc, det=dc), 0,
                                               self.pretension + W[:m, c], dt)
                self.stats.refactorisations += 1
        # Newmark updates with the accepted a_{n+1}
        u[...] = u_pred + c_u * a_new
        v[...] = v_pred + c_v * a_new
        a[...] = a_new
        self.stats.substeps += k
        self.stats.max_iterations = max(self.stats.max_iterations, int(total.max(initial=0)))

    @staticmethod
    def _groups(matrices, cols) -> list[list[int]]:
        """Positions in ``cols`` that share a matrix, grouped."""
        groups: dict[int, list[int]] = {}
        for j, c in enumerate(cols):
            groups.setdefault(id(matrices[c]), []).append(j)
        return list(groups.values())

    def _fail(self, t, r, rscale, estate, j, c) -> None:
        e, det, strain = self.body.elasticity.worst_element(estate, j)
        rel = float(np.linalg.norm(r) / max(rscale, np.finfo(float).tiny))
        nodes = self.body.elasticity.tets[e].tolist()
        raise NewtonFailure(t, rel, e, c, f"nodes {nodes}, det F = {det:.3g}, largest strain {strain:.3g}")

    # -- trajectories ---------------------------------------------------------------------
    def _check_inputs(self, inputs: np.ndarray) -> np.ndarray:
        return input_columns(inputs, self.m, "nonlinear plant")

    def iterate(self, x0: np.ndarray, inputs: np.ndarray) -> Iterator[np.ndarray]:
        """Yield the sampled states ``x_0 … x_T`` (2n, k) one period at a time."""
        return sampled_states(self, x0, inputs, "nonlinear plant")

    def simulate(self, x0: np.ndarray, inputs: np.ndarray,
                 progress: Callable[[str, float], None] | None = None) -> np.ndarray:
        """Sampled states ``(T+1, 2n, k)`` of ``k`` trajectories (see :meth:`iterate`)."""
        U = self._check_inputs(inputs)
        T = U.shape[0]
        out = np.empty((T + 1, self.nx, U.shape[2]))
        for t, x in enumerate(self.iterate(x0, U)):
            out[t] = x
            if progress is not None and t > 0 and (t % PROGRESS_EVERY == 0 or t == T):
                progress("nonlinear plant", t / T)
        return out


class CorotationalPlant:
    """The nonlinear robot as a :class:`~softtrack_cli.simulate.loop_plants.LoopPlant`.

    Build it with :meth:`build`. Its outputs are those of the deformed body, in the rows of
    the model's ``C_m``, ``C_t``: ``y = T (b(u) − b(u0))`` with ``b`` the marker
    displacements and cable shortenings (:meth:`~softtrack_cli.fem.corotational.
    CorotationalBody.base_outputs`) and ``T`` the combinations the model's rows make of them
    (:func:`~softtrack_cli.fem.corotational.output_combinations`), measured from the
    equilibrium as the linear model's ``C q`` is.

    Attributes
    ----------
    stepper : CorotationalStepper
    h : float, s
    m, p_m, p_t, n_force : int
    force_basis : (3, n_force) float
    C_m, C_t : (p, n) csr_matrix
        The output rows linearised at ``u0`` (the measurement-noise model of the loop uses
        them).
    W : (2n, r) float or None
        Reduced basis: ``x_r = Wᵀ x``, ``x = (v, u − u0)``.
    kind : str
        ``"corotational"``.
    """

    kind = "corotational"

    def __init__(self, stepper: CorotationalStepper, T_m: np.ndarray, T_t: np.ndarray, m: int,
                 W: np.ndarray | None, force_basis: np.ndarray) -> None:
        self.stepper = stepper
        body = stepper.body
        self.T_m, self.T_t = np.asarray(T_m, float), np.asarray(T_t, float)
        self.m = int(m)
        self.n = stepper.n
        self.h = stepper.h
        self.n_force = stepper.n_load
        self.force_basis = np.asarray(force_basis, float).reshape(3, -1)
        if self.force_basis.shape[1] != self.n_force:
            raise InputError(f"force_basis has {self.force_basis.shape[1]} columns, the plant {self.n_force} loads")
        self.p_m, self.p_t = self.T_m.shape[0], self.T_t.shape[0]
        self._b0 = body.base_outputs(stepper.u0)[:, 0]
        J0 = body.base_output_jacobian(stepper.u0)
        self.C_m = sp.csr_matrix(sp.csr_matrix(self.T_m) @ J0)
        self.C_t = sp.csr_matrix(sp.csr_matrix(self.T_t) @ J0)
        if W is not None:
            W = np.asarray(W, float)
            if W.shape[0] != 2 * self.n:
                raise InputError(f"reduced basis W has {W.shape[0]} rows, the plant has 2n = {2 * self.n}")
        self.W = W

    @classmethod
    def build(cls, body: CorotationalBody, mech: MechanicalModel, h: float, *, substeps: int | None = None,
              rho_inf: float | None = None, load: sp.spmatrix | None = None,
              force_basis: np.ndarray | None = None, W: np.ndarray | None = None,
              equilibrium: Equilibrium | None = None, backend: str = "auto") -> "CorotationalPlant":
        """The nonlinear plant of a body and its linear model.

        Parameters
        ----------
        body : CorotationalBody
            The same mesh, material and free DOFs as ``mech``.
        mech : MechanicalModel
            ``M``, Rayleigh coefficients, ``λ0``, output rows (linearised at
            ``mech.equilibrium`` or at rest).
        h : float, s
        substeps, rho_inf : optional
            Defaults :data:`DEFAULT_NONLINEAR_SUBSTEPS` and
            :data:`~softtrack_cli.model.plant.DEFAULT_RHO_INF`.
        load : (n, 3) sparse or None
            Load matrix of the external force (``model.loads.point_load``, ``region_load``).
        force_basis : (3, q) float or None
            Orthonormal force directions carried (``model.loads.force_directions``); None:
            all three.
        W : (2n, r) float or None
        equilibrium : Equilibrium or None
            ``u0``; None: solved by Newton (from ``mech.equilibrium`` when it has one).
        backend : str

        Raises
        ------
        InputError
            The body and the model do not match (DOFs, cables, output rows).
        NumericalError
            No equilibrium under the pretension and gravity.
        """
        if body.n != mech.n:
            raise InputError(f"nonlinear plant: the body has {body.n} free DOFs, the model {mech.n}")
        if tuple(body.cables.names) != tuple(mech.cable_names):
            raise InputError(f"nonlinear plant: the body's cables {list(body.cables.names)} are not the "
                             f"model's {list(mech.cable_names)}")
        u_lin = np.zeros(body.n) if mech.equilibrium is None else np.asarray(mech.equilibrium, float)
        J = body.base_output_jacobian(u_lin)
        T_m = output_combinations(mech.C_m, J, "C_m")
        T_t = output_combinations(mech.C_t, J, "C_t")
        if equilibrium is None:
            equilibrium = solve_equilibrium(body, mech.pretension, start=mech.equilibrium, backend=backend)
        columns, basis = None, np.zeros((3, 0))
        if load is not None:
            load = sp.csr_matrix(load)
            if load.shape != (mech.n, 3):
                raise InputError(f"push load matrix has shape {load.shape}, expected (n, 3) = ({mech.n}, 3)")
            basis = np.eye(3) if force_basis is None else np.asarray(force_basis, float).reshape(3, -1)
            if not np.allclose(basis.T @ basis, np.eye(basis.shape[1]), rtol=0, atol=1e-12):
                raise InputError("force_basis must have orthonormal columns (force_directions)")
            if basis.shape[1]:
                columns = sp.csr_matrix(load @ sp.csr_matrix(basis))
        elif force_basis is not None and np.asarray(force_basis).size:
            raise InputError("force_basis needs a load matrix (load=)")
        stepper = CorotationalStepper(
            body, mech.M, (mech.rayleigh_mass, mech.rayleigh_stiffness), mech.pretension, h,
            substeps=DEFAULT_NONLINEAR_SUBSTEPS if substeps is None else substeps,
            rho_inf=DEFAULT_RHO_INF if rho_inf is None else rho_inf, load=columns,
            equilibrium=equilibrium, backend=backend)
        return cls(stepper, T_m, T_t, mech.m, W, basis)

    # -- LoopPlant ------------------------------------------------------------------------
    def initial(self) -> NonlinearState:
        """The equilibrium ``u0`` at rest."""
        return self.stepper.rest_state(1)

    def step(self, state: NonlinearState, u: np.ndarray, force: np.ndarray | None = None) -> NonlinearState:
        """One control period with ``u`` (m,) N and the external force (3,) N held."""
        from ..model.loads import force_coordinates

        c = force_coordinates(self.force_basis, force, "plant step")
        w = np.concatenate([np.asarray(u, float).reshape(-1), c])
        return self.stepper.step(state, w)

    def outputs_batch(self, state: NonlinearState) -> tuple[np.ndarray, np.ndarray]:
        """``(y_m, y_t)`` of every column, (p_m, k), (p_t, k)."""
        db = self.stepper.body.base_outputs(state.u) - self._b0[:, None]
        return self.T_m @ db, self.T_t @ db

    def outputs(self, state: NonlinearState) -> tuple[np.ndarray, np.ndarray]:
        """``(y_m, y_t)`` of the deformed body, (p_m,), (p_t,) (class notes)."""
        ym, yt = self.outputs_batch(state)
        return ym[:, 0], yt[:, 0]

    def sampled(self, state: NonlinearState) -> np.ndarray:
        """``x = (v, u − u0)``, (2n,)."""
        return self.stepper.sample(state)[:, 0]

    def reduced_state(self, state: NonlinearState) -> np.ndarray | None:
        """``x_r = W_rᵀ x`` (r,) or None without a basis."""
        if self.W is None:
            return None
        return self.W.T @ self.sampled(state)

    # -- many trajectories at once (stage bound) --------------------------------------------
    def iterate(self, inputs: np.ndarray, progress: Callable[[str, float], None] | None = None
                ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Yield ``(x, y_m, y_t)`` at ``t = 0, h, …, T h`` for ``k`` trajectories from rest.

        The columns are integrated together (one vectorised element pass, shared solves while
        they share the equilibrium's matrix; :class:`CorotationalStepper`). The outputs are
        those of the deformed body (class notes), not ``C q``.

        Parameters
        ----------
        inputs : (T, m + n_force, k) float, N
            Cable inputs ``λ − λ0`` then load coordinates (a (T, m) array is one trajectory).
        progress : callable(str, float) or None

        Yields
        ------
        x : (2n, k) float
            ``(v, u − u0)``.
        y_m : (p_m, k) float
        y_t : (p_t, k) float
        """
        U = self.stepper._check_inputs(inputs)
        T, _, k = U.shape
        state = self.stepper.rest_state(k)
        for t in range(T + 1):
            ym, yt = self.outputs_batch(state)
            yield self.stepper.sample(state), ym, yt
            if t == T:
                break
            state = self.stepper.step(state, U[t])
            if progress is not None and (t + 1) % PROGRESS_EVERY == 0:
                progress("nonlinear plant", (t + 1) / T)
