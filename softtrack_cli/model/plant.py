"""The accurate full-order plant: generalised-α integration of M, D, K under a held input.

Method.md §8: the backward-Euler model at ``h`` is the design model, not the robot. The
robot integrates the same linearised mechanics ::

    M q'' + D q' + K q = Hᵀ u(t),       u(t) = u_j  for  t ∈ [j h, (j+1) h)   (zero-order hold)

accurately, with ``substeps`` steps of ``Δt = h / substeps`` of the generalised-α method
(Chung and Hulbert) per control period. The method is second-order accurate and damps the
high-frequency end: every root of its amplification matrix tends to ``−ρ∞`` as ``ωΔt → ∞``,
so the stiff FEM modes map to ``|z| ≈ ρ∞^substeps`` per period instead of the ``+0.999``
the trapezoidal rule (``ρ∞ = 1``) leaves (method.md §8).

One substep from ``(q_n, v_n, a_n)`` with the force ``f = Hᵀ u_j`` held over the period ::

    q_{n+1} = q_n + Δt v_n + Δt² ((1/2 − β) a_n + β a_{n+1})
    v_{n+1} = v_n + Δt ((1 − γ) a_n + γ a_{n+1})
    M a_{n+1−α_m} + D v_{n+1−α_f} + K q_{n+1−α_f} = f,     x_{n+1−α} = (1 − α) x_{n+1} + α x_n

    α_m = (2ρ∞ − 1)/(ρ∞ + 1),  α_f = ρ∞/(ρ∞ + 1),  γ = 1/2 − α_m + α_f,  β = (1 − α_m + α_f)²/4

so each substep is one solve with the SPD matrix
``S_α = (1 − α_m) M + (1 − α_f) γ Δt D + (1 − α_f) β Δt² K``, factorised once.

The input jump at a period boundary. The acceleration of the exact solution jumps by
``M⁻¹Hᵀ(u_{j+1} − u_j)`` there; left alone, the algorithmic acceleration carries the old
input into the first substep and the method drops to first order (the error against the
exact ZOH solution then halves, not quarters, when ``substeps`` doubles). The plant adds the
jump exactly, with ``Z = M⁻¹Hᵀ`` computed once (one M solve with m right-hand sides). To keep
the period map linear in (state, input) without remembering the previous input, the internal
state stores the *input-free* acceleration ``ã = a − Z u_held`` (for a consistent state,
``ã = −M⁻¹(D v + K q)``): a period starts with ``a = ã + Z u_j`` and ends storing
``ã = a − Z u_j``.

Internal state and sampled state. The internal state is ``(v, q, ã)``, stored as a
:class:`PlantState`; as a vector it is ordered ``z = (v, q, ã) ∈ R^{3n}`` so that its first
``2n`` entries are the sampled state ``x = (v, q)`` of the descriptor model (48). The map
over one control period, ``z⁺ = Φ z + Γ u``, is exactly linear (:meth:`AccuratePlant.period_map`,
:meth:`AccuratePlant.period_operator`, :meth:`AccuratePlant.period_input_matrix`).

The filtered jump (option ``input_jump="filtered"``). The exact jump ``M⁻¹HᵀΔu`` is the
continuous solution's, but the stiff, overdamped FEM modes cannot follow it within a substep:
generalised-α turns their share of it into a transient that dwarfs the static response
(on the trunk, a 0.15 N cable step gave a local strain of 184 % at the cable's end with 5
substeps and 19 % with 20, against 1.7 % static). ``Z = (1 − α_m) S_α⁻¹ Hᵀ`` equals
``M⁻¹Hᵀ`` to ``O(ωΔt)`` in the modes the substeps resolve, so the method stays second
order (the trunk's tip response to random cable holds: 4.30 % against 4.29 % error at 5
substeps, 0.278 % against 0.277 % at 20, both measured against 200 substeps), and keeps the
stiff modes within 30 % of their static response (2.2 % local strain at 5 substeps). A
linear plant's outputs do not see the difference; the nonlinear plant
(:mod:`softtrack_cli.simulate.nonlinear_plant`) needs it, and its small motions are this
plant with the filtered jump.

One sparse product per substep (Rayleigh damping). With ``D = a_M M + a_K K`` the substep
matrix is ``S_α = c_M M + c_K K``, ``c_M = (1 − α_m) + (1 − α_f)γΔt a_M``,
``c_K = (1 − α_f)βΔt² + (1 − α_f)γΔt a_K``. The right-hand side is ``f − M p − K w`` with
``p = α_m a + a_M v_d``, ``w = q_d + a_K v_d`` (``v_d``, ``q_d`` the predictors above), and
``M = (S_α − c_K K)/c_M`` turns the solve into ::

    a_{n+1} = S_α⁻¹ (f − K (w − (c_K/c_M) p)) − p / c_M

one product with ``K`` instead of one with ``M`` and one with ``K`` (the same integrator; only
the rounding differs). ``p`` and ``w − (c_K/c_M) p`` are fixed combinations of ``(q, v, a)``.

Threads. The columns of a step (trajectories) are independent. With ``threads ≥ 2`` they are
cut into fixed contiguous slices (:func:`column_blocks`, a function of ``k`` and the thread
count only), and each thread of a pool that lives with the plant (:meth:`AccuratePlant.close`)
runs the whole substep loop on its own slice. That pays only when the solves run at the same
time, i.e. when the factorisation backend releases the GIL while it solves (SciPy's SuperLU
does: two threads stepping 4 or 7 trunk columns (n = 4551) ran 1.4× as fast as one).
CHOLMOD through scikit-sparse 0.4.16 holds it, and so does cvxopt's (its solve also takes the
columns one at a time): two threads solving two halves took as long as one thread solving both, and a 4-column solve costs less than two 2-column ones, so on two
free cores threaded trunk steps of 2–7 columns were 3–60 % slower than one thread, whether
the threads split the solves or shared one solve and split only the sparse products. With
such a backend a step therefore stays in the calling thread (:data:`GIL_FREE_SOLVE_BACKENDS`,
:meth:`AccuratePlant.column_split`); CHOLMOD in one thread is still 3–5× faster per period
than SuperLU in two.

A column's arithmetic is elementwise or a per-column sparse product, except the solve: a
multi-column triangular solve (BLAS ``trsm``/``gemm``) may round a column differently
according to how many columns it is solved with, so a threaded step can differ from the
one-thread step at rounding level (tests/test_plant_threads.py).
"""

from __future__ import annotations

import os
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import DEFAULT_RHO_INF, DEFAULT_SUBSTEPS
from ..errors import InputError, ParameterError
from ..fem.types import as_columns
from ..linsolve import Factor, factorize

#: Relative symmetry tolerance for M, D, K (they must be symmetric for the SPD factorisation
#: of S_α; assembly gives exact symmetry up to summation-order rounding).
SYMMETRY_RTOL: float = 1e-10

#: D is used as ``a_M M + a_K K`` (one sparse product per substep instead of three) when
#: it matches that within this relative tolerance (assembly rounding only).
RAYLEIGH_RTOL: float = 1e-12

#: Progress is reported every this many control periods.
PROGRESS_EVERY: int = 25

#: How the acceleration jumps at a period boundary (module notes): ``"exact"`` adds
#: ``M⁻¹HᵀΔu``, ``"filtered"`` adds ``(1 − α_m) S_α⁻¹HᵀΔu``.
INPUT_JUMPS: tuple[str, ...] = ("exact", "filtered")

#: Default jump of the linear plant: the exact one (the certified figures use it).
DEFAULT_INPUT_JUMP: str = "exact"

#: Threads are used only when a step has k ≥ 2 columns and n·k is at least this: below it
#: the hand-over to a worker costs more than half a period's work (3-D FEM beams, SuperLU,
#: two free cores: n·k = 1080 ran 0.75× as fast with two threads, 2160 1.08×, 3840 1.32×,
#: 9000 1.78×).
THREAD_MIN_WORK: int = 2048

#: Factorisation backends whose solve releases the GIL, so that threads can solve their own
#: column slices at the same time (SuperLU in SciPy does; scikit-sparse 0.4.16 and cvxopt call
#: cholmod_solve holding it). With any other backend a step does not use threads (module notes).
GIL_FREE_SOLVE_BACKENDS: frozenset[str] = frozenset({"splu"})

#: Column slices up to this width are multiplied by a sparse matrix one column at a time:
#: on the trunk SciPy's one-vector CSR kernel is 1.2–2× faster per column than its
#: multi-vector kernel for 2–5 columns, and slower from 6 or 7 (the result is the same
#: sum in the same order either way).
COLUMN_LOOP_MAX: int = 5


def generalized_alpha_parameters(rho_inf: float) -> tuple[float, float, float, float]:
    """The Chung–Hulbert parameters for a spectral radius at infinity ``ρ∞``.

    Parameters
    ----------
    rho_inf : float in [0, 1]
        ``ρ∞ = 1`` is the (non-dissipative) trapezoidal rule, ``ρ∞ = 0`` annihilates the
        highest frequencies in one step.

    Returns
    -------
    alpha_m, alpha_f, gamma, beta : float
        ``α_m = (2ρ∞ − 1)/(ρ∞ + 1)``, ``α_f = ρ∞/(ρ∞ + 1)``, ``γ = 1/2 − α_m + α_f``,
        ``β = (1 − α_m + α_f)²/4`` (second-order accurate, unconditionally stable).
    """
    rho = float(rho_inf)
    if not (np.isfinite(rho) and 0.0 <= rho <= 1.0):
        raise ParameterError("rho_inf", f"must lie in [0, 1], got {rho_inf!r}")
    alpha_m = (2.0 * rho - 1.0) / (rho + 1.0)
    alpha_f = rho / (rho + 1.0)
    gamma = 0.5 - alpha_m + alpha_f
    beta = 0.25 * (1.0 - alpha_m + alpha_f) ** 2
    return alpha_m, alpha_f, gamma, beta


def control_period(h: float, substeps: int) -> tuple[float, int]:
    """The control period and its number of substeps, checked: ``(h, substeps)`` as a float
    (s, > 0) and an int (≥ 1).

    Raises
    ------
    ParameterError
        ``h`` not a positive finite number, or ``substeps`` not an integer ≥ 1.
    """
    if not (np.isfinite(h) and h > 0):
        raise ParameterError("h", f"the control period must be positive, got {h!r}")
    if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
        raise ParameterError("substeps", f"must be an integer ≥ 1, got {substeps!r}")
    return float(h), int(substeps)


@dataclass(frozen=True, eq=False)
class PlantState:
    """Internal state of :class:`AccuratePlant` for ``k`` trajectories (columns).

    Attributes
    ----------
    v : (n, k) float, m/s
        Nodal velocities.
    q : (n, k) float, m
        Nodal displacements from the equilibrium.
    a_free : (n, k) float, m/s²
        Input-free algorithmic acceleration ``ã = a − M⁻¹Hᵀu_held`` (see the module notes);
        ``−M⁻¹(D v + K q)`` for a consistent state.
    """

    v: np.ndarray
    q: np.ndarray
    a_free: np.ndarray

    @property
    def k(self) -> int:
        """Number of trajectories."""
        return self.v.shape[1]

    def to_vector(self) -> np.ndarray:
        """The state as ``z = (v, q, ã)``, (3n, k); ``z[:2n]`` is the sampled state ``x``."""
        return np.vstack([self.v, self.q, self.a_free])

    @classmethod
    def from_vector(cls, z: np.ndarray, n: int) -> "PlantState":
        """Inverse of :meth:`to_vector`; ``z`` is (3n,) or (3n, k)."""
        z = np.asarray(z)
        if z.ndim == 1:
            z = z[:, None]
        if z.shape[0] != 3 * n:
            raise InputError(f"plant state vector has {z.shape[0]} rows, expected 3n = {3 * n}")
        return cls(v=z[:n], q=z[n : 2 * n], a_free=z[2 * n :])


def mechanical_energy(M: sp.spmatrix, K: sp.spmatrix, v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``½ vᵀMv + ½ qᵀKq`` per column, J: the energy an impulse response is truncated on.

    Parameters
    ----------
    M, K : (n, n) sparse
        Mass (kg) and stiffness (N/m).
    v, q : (n, k) float
        Velocities (m/s) and displacements (m).

    Returns
    -------
    (k,) float
    """
    return 0.5 * (np.einsum("ij,ij->j", v, M @ v) + np.einsum("ij,ij->j", q, K @ q))


@dataclass(frozen=True, eq=False)
class ImpulsePrefix:
    """The first ``J`` periods of a plant's impulse response to its ``m`` inputs, and the state
    where they end, so that the response can be continued instead of recomputed.

    Column ``i`` is the response to a unit input ``i`` held over the first period, from rest
    (the pulse stage ``bound`` superposes, and the cable columns of
    :class:`~softtrack_cli.simulate.loop_plants.ImpulseResponsePlant`).

    Attributes
    ----------
    markov : (J, p, m) float
        ``markov[j − 1]``: the outputs ``[C_m q; C_t q; W_rᵀ x]`` ``j`` periods after the
        pulse (m for marker rows; ``W_rᵀ x`` in reduced coordinates).
    energy : (J, m) float, J
        :func:`mechanical_energy` of each column after ``j`` periods.
    state : PlantState
        ``k = m`` columns, the internal state after ``J`` periods.
    substeps : int
    rho_inf : float
        The plant that produced it (a different plant's response cannot be continued).
    """

    markov: np.ndarray
    energy: np.ndarray
    state: PlantState
    substeps: int
    rho_inf: float

    def __post_init__(self) -> None:
        J, _, m = np.shape(self.markov)
        if J < 1:
            raise InputError("impulse prefix: at least one period is needed")
        if np.shape(self.energy) != (J, m):
            raise InputError(f"impulse prefix: energy has shape {np.shape(self.energy)}, expected {(J, m)}")
        if self.state.k != m:
            raise InputError(f"impulse prefix: the state has {self.state.k} columns, the response {m} inputs")

    @property
    def periods(self) -> int:
        """``J``."""
        return self.markov.shape[0]

    @property
    def m(self) -> int:
        """Inputs (columns)."""
        return self.markov.shape[2]


def input_columns(inputs: np.ndarray, m: int, what: str) -> np.ndarray:
    """Held inputs as ``(T, m, k)`` (a ``(T, m)`` array is one trajectory), N.

    Raises
    ------
    InputError
        Another shape, named after the plant ``what``.
    """
    U = np.asarray(inputs, dtype=float)
    if U.ndim == 2:
        U = U[:, :, None]
    if U.ndim != 3 or U.shape[1] != m:
        raise InputError(f"{what}: inputs must have shape (T, {m}, k), got {np.shape(inputs)}")
    return U


def sampled_states(plant, x0: np.ndarray, inputs: np.ndarray, what: str) -> Iterator[np.ndarray]:
    """The sampled states ``x_0, x_1, …, x_T`` (2n, k) of a plant that offers
    ``initial_state``, ``step`` and ``sample`` (the accurate and the nonlinear plant), one
    period at a time; one ``x0`` column is shared by all trajectories.

    Raises
    ------
    InputError
        Inputs or ``x0`` of the wrong shape, named after the plant ``what``.
    """
    U = input_columns(inputs, plant.m, what)
    X0 = as_columns(x0, plant.nx, "x0")
    if X0.shape[1] == 1 and U.shape[2] > 1:
        X0 = np.repeat(X0, U.shape[2], axis=1)
    if X0.shape[1] != U.shape[2]:
        raise InputError(f"{what}: x0 has {X0.shape[1]} columns, inputs have {U.shape[2]}")
    return _states(plant, X0, U)


def _states(plant, X0: np.ndarray, U: np.ndarray) -> Iterator[np.ndarray]:
    state = plant.initial_state(X0)
    yield plant.sample(state)
    for t in range(U.shape[0]):
        state = plant.step(state, U[t])
        yield plant.sample(state)


def _check_square(A: sp.spmatrix, n: int, name: str) -> sp.csr_matrix:
    A = sp.csr_matrix(A, dtype=float)
    if A.shape != (n, n):
        raise InputError(f"accurate plant: {name} has shape {A.shape}, expected ({n}, {n})")
    asym = abs(A - A.T).max() if A.nnz else 0.0
    scale = abs(A).max() if A.nnz else 0.0
    if asym > SYMMETRY_RTOL * max(scale, np.finfo(float).tiny):
        raise InputError(
            f"accurate plant: {name} is not symmetric (max |{name} − {name}ᵀ| = {asym:.3e}, "
            f"max |{name}| = {scale:.3e})"
        )
    return A


def default_threads() -> int:
    """Worker threads of a plant built with ``threads=None``: ``min(2, os.cpu_count())``."""
    return max(1, min(2, os.cpu_count() or 1))


def column_blocks(k: int, parts: int) -> list[slice]:
    """Cut ``k`` columns into ``min(parts, k)`` contiguous slices, the first ones wider.

    The split depends on ``(k, parts)`` only, never on timing, so a threaded step gives the
    same columns to the same slices every time.

    Parameters
    ----------
    k : int ≥ 1
    parts : int ≥ 1

    Returns
    -------
    list of slice
        Widths differ by at most one and add up to ``k``.
    """
    parts = max(1, min(int(parts), int(k)))
    base, extra = divmod(int(k), parts)
    out, start = [], 0
    for i in range(parts):
        stop = start + base + (1 if i < extra else 0)
        out.append(slice(start, stop))
        start = stop
    return out


def _spmm(A: sp.csr_matrix, X: np.ndarray) -> np.ndarray:
    """``A X`` for a Fortran-ordered (n, k) block, returned Fortran-ordered.

    Up to :data:`COLUMN_LOOP_MAX` columns, one CSR product per column (faster there); each
    entry is the same sum in the same order as in the multi-vector kernel.
    """
    k = X.shape[1]
    if k <= COLUMN_LOOP_MAX:
        out = np.empty((k, A.shape[0]))
        for j in range(k):
            out[j] = A @ X[:, j]
        return out.T
    return np.asfortranarray(A @ np.ascontiguousarray(X))


def _run_blocks(pool: ThreadPoolExecutor | None, work: Callable[[slice], None],
                blocks: Sequence[slice]) -> None:
    """``work(b)`` for every block: the first in the calling thread, the others in ``pool``.

    Waits for all of them before re-raising the first error, so no worker still writes into
    the shared arrays when the caller sees it.
    """
    if pool is None or len(blocks) == 1:
        for b in blocks:
            work(b)
        return
    futures = [pool.submit(work, b) for b in blocks[1:]]
    error: BaseException | None = None
    try:
        work(blocks[0])
    except BaseException as exc:  # noqa: BLE001 - re-raised below, after the workers
        error = exc
    for fut in futures:
        exc = fut.exception()
        if exc is not None and error is None:
            error = exc
    if error is not None:
        raise error


class AccuratePlant:
    """The full-order robot: generalised-α with ``substeps`` per period, ZOH input (§8).

    Parameters
    ----------
    M : (n, n) sparse, kg
        Mass, SPD.
    D : (n, n) sparse, N s/m
        Damping, symmetric positive semidefinite (Rayleigh ``a_M M + a_K K``).
    K : (n, n) sparse, N/m
        Stiffness, SPD on the free DOFs.
    H : (m, n) sparse or dense, dimensionless
        Cable matrix; the nodal forces are ``Hᵀ u`` (N).
    h : float, s
        Control (sampling) period; the input is held over it.
    substeps : int ≥ 1
        Generalised-α steps per period, ``Δt = h / substeps``.
    rho_inf : float in [0, 1]
        Spectral radius at infinity ``ρ∞`` (see :func:`generalized_alpha_parameters`).
    backend : {"auto", "cholmod", "cvxopt", "splu"}
        Sparse factorisation backend (``softtrack_cli.linsolve``).
    rayleigh : (a_M, a_K) or None, (1/s, s)
        When ``D = a_M M + a_K K`` (checked to ``RAYLEIGH_RTOL``), each substep needs one
        sparse product (with ``K``) instead of three, and ``S_α = c_M M + c_K K`` is formed
        from the same coefficients (module notes); otherwise ignored (``D`` is used as given).
    threads : int ≥ 1 or None
        Threads sharing the columns of a step (module notes); None: :func:`default_threads`.
        1 runs everything in the calling thread. Threads are used for steps with ``k ≥ 2``
        columns and ``n·k ≥ THREAD_MIN_WORK``, when the backend's solve releases the GIL.
    input_jump : {"exact", "filtered"}
        The acceleration jump at a period boundary (module notes).

    Notes
    -----
    Construction factorises ``S_α`` (SPD) and ``M`` once and computes ``Z = M⁻¹Hᵀ``; every
    control period then costs ``substeps`` solves with ``S_α``. The thread pool is started at
    the first step that uses it and stopped by :meth:`close` (or ``with AccuratePlant(...)
    as plant:``, or when the plant is garbage-collected). It is a
    :class:`~softtrack_cli.model.simulator.Simulator`.
    """

    #: How reports name this plant (:class:`~softtrack_cli.model.simulator.Simulator`).
    kind = "accurate"

    def __init__(
        self,
        M: sp.spmatrix,
        D: sp.spmatrix,
        K: sp.spmatrix,
        H: sp.spmatrix | np.ndarray,
        h: float,
        substeps: int = DEFAULT_SUBSTEPS,
        rho_inf: float = DEFAULT_RHO_INF,
        backend: str = "auto",
        rayleigh: tuple[float, float] | None = None,
        threads: int | None = None,
        input_jump: str = DEFAULT_INPUT_JUMP,
    ) -> None:
        n = sp.csr_matrix(M).shape[0]
        if input_jump not in INPUT_JUMPS:
            raise ParameterError("input_jump", f"must be one of {INPUT_JUMPS}, got {input_jump!r}")
        self.input_jump = input_jump
        self._M = _check_square(M, n, "M")
        self._D = _check_square(D, n, "D")
        self._K = _check_square(K, n, "K")
        H = sp.csr_matrix(H, dtype=float)
        if H.shape[1] != n:
            raise InputError(f"accurate plant: H has {H.shape[1]} columns, M has {n} rows")
        self._H = H
        self._Ht = sp.csr_matrix(H.T)
        self.h, self.substeps = control_period(h, substeps)
        self.rho_inf = float(rho_inf)
        self.alpha_m, self.alpha_f, self.gamma, self.beta = generalized_alpha_parameters(rho_inf)
        self.dt = self.h / self.substeps
        self.backend = backend
        if threads is None:
            threads = default_threads()
        if isinstance(threads, bool) or int(threads) != threads or threads < 1:
            raise ParameterError("threads", f"must be an integer ≥ 1 or None, got {threads!r}")
        self.threads = int(threads)
        self._rayleigh: tuple[float, float] | None = None
        if rayleigh is not None:
            a_M, a_K = float(rayleigh[0]), float(rayleigh[1])
            gap = abs(self._D - (a_M * self._M + a_K * self._K)).max() if self._D.nnz else 0.0
            scale = abs(self._D).max() if self._D.nnz else 0.0
            if gap <= RAYLEIGH_RTOL * max(scale, np.finfo(float).tiny):
                self._rayleigh = (a_M, a_K)
        am, af, g, b, dt = self.alpha_m, self.alpha_f, self.gamma, self.beta, self.dt
        # predictors: v_d = v + c_v a, q_d = q + c_qv v + c_qa a (the α_f-weighted states
        # with the a_{n+1} parts moved into S_α)
        c_v = (1.0 - af) * (1.0 - g) * dt
        c_qv = (1.0 - af) * dt
        c_qa = (1.0 - af) * (0.5 - b) * dt * dt
        self._pred = (c_v, c_qv, c_qa)
        # updates: q⁺ = q + Δt v + e_a a + e_n a⁺, v⁺ = v + g_a a + g_n a⁺
        self._upd = (dt, dt * dt * (0.5 - b), dt * dt * b, dt * (1.0 - g), dt * g)
        if self._rayleigh is not None:
            a_M, a_K = self._rayleigh
            c_M = (1.0 - am) + (1.0 - af) * g * dt * a_M
            c_K = (1.0 - af) * b * dt * dt + (1.0 - af) * g * dt * a_K
            ratio = c_K / c_M
            p_a = am + a_M * c_v  # p = a_M v + p_a a
            # w̃ = w − (c_K/c_M) p = q + w_v v + w_a a;  p/c_M = r_v v + r_a a  (module notes)
            self._ray_coef = (c_qv + a_K - ratio * a_M, c_qa + a_K * c_v - ratio * p_a,
                              a_M / c_M, p_a / c_M)
            S_alpha = c_M * self._M + c_K * self._K
        else:
            self._ray_coef = None
            S_alpha = (1.0 - am) * self._M + ((1.0 - af) * g * dt) * self._D + ((1.0 - af) * b * dt * dt) * self._K
        self._S_factor: Factor = factorize(sp.csc_matrix(S_alpha), spd=True, backend=backend)
        self._M_factor: Factor = factorize(sp.csc_matrix(self._M), spd=True, backend=backend)
        self._split_solves = self._S_factor.backend in GIL_FREE_SOLVE_BACKENDS
        # Z = M⁻¹Hᵀ (or (1 − α_m) S_α⁻¹Hᵀ, filtered): the jump of the acceleration per unit
        # input jump, (n, m).
        if input_jump == "filtered":
            self._Z = (1.0 - self.alpha_m) * np.asarray(self._S_factor.solve(self._Ht.toarray()))
        else:
            self._Z = np.asarray(self._M_factor.solve(self._Ht.toarray()))
        if self._Z.ndim == 1:
            self._Z = self._Z[:, None]
        self._Gamma: np.ndarray | None = None
        self.n_solves = 0
        self._pool: ThreadPoolExecutor | None = None
        self._pool_finalizer: weakref.finalize | None = None

    @classmethod
    def from_mechanical(
        cls,
        mech,
        h: float,
        substeps: int = DEFAULT_SUBSTEPS,
        rho_inf: float = DEFAULT_RHO_INF,
        backend: str = "auto",
        threads: int | None = None,
        input_jump: str = DEFAULT_INPUT_JUMP,
    ) -> "AccuratePlant":
        """Build the plant of a :class:`~softtrack_cli.fem.types.MechanicalModel`."""
        return cls(
            mech.M, mech.D, mech.K, mech.H, h, substeps=substeps, rho_inf=rho_inf, backend=backend,
            rayleigh=(mech.rayleigh_mass, mech.rayleigh_stiffness), threads=threads,
            input_jump=input_jump,
        )

    @property
    def uses_rayleigh(self) -> bool:
        """True when the substeps use ``D = a_M M + a_K K`` (one product instead of three)."""
        return self._rayleigh is not None

    # -- the thread pool ------------------------------------------------------------------
    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads - 1,
                                            thread_name_prefix="softtrack-plant")
            # stop the workers with the plant even when close() is never called
            self._pool_finalizer = weakref.finalize(self, self._pool.shutdown, wait=True)
        return self._pool

    def close(self) -> None:
        """Stop the worker threads (idempotent; a later threaded step starts a new pool)."""
        if self._pool_finalizer is not None:
            self._pool_finalizer()
        self._pool = None
        self._pool_finalizer = None

    def __enter__(self) -> "AccuratePlant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def uses_threads(self) -> bool:
        """True when steps with enough columns are shared by threads (module notes)."""
        return self.threads > 1 and self._split_solves

    def column_split(self, k: int) -> list[slice]:
        """The column slices a ``k``-column step is cut into (one slice: no threads)."""
        if not self.uses_threads or k < 2 or self.n * k < THREAD_MIN_WORK:
            return [slice(0, int(k))]
        return column_blocks(k, self.threads)

    # -- sizes ----------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of DOFs."""
        return self._M.shape[0]

    @property
    def nx(self) -> int:
        """Size of the sampled state ``x = (v, q)``, ``2n``."""
        return 2 * self.n

    @property
    def n_internal(self) -> int:
        """Size of the internal state ``z = (v, q, ã)``, ``3n``."""
        return 3 * self.n

    @property
    def m(self) -> int:
        """Number of inputs (cables)."""
        return self._H.shape[0]

    # -- states ---------------------------------------------------------------------------
    def initial_state(self, x0: np.ndarray) -> PlantState:
        """A consistent internal state from a sampled state ``x0 = (v, q)``.

        The acceleration follows from the equation of motion: ``ã = −M⁻¹(D v + K q)`` (one M
        solve for all columns; none when ``x0`` is zero). It does not depend on the input,
        which :meth:`step` adds as ``M⁻¹Hᵀu``.

        Parameters
        ----------
        x0 : (2n,) or (2n, k) float
            Velocities (m/s) then displacements (m).

        Returns
        -------
        PlantState
        """
        X = as_columns(x0, self.nx, "x0")
        n = self.n
        v, q = X[:n].copy(), X[n:].copy()
        if not np.any(X):
            a = np.zeros_like(v)
        else:
            a = -np.asarray(self._M_factor.solve(self._D @ v + self._K @ q)).reshape(v.shape)
        return PlantState(v=v, q=q, a_free=a)

    def zero_state(self, k: int = 1) -> PlantState:
        """The equilibrium (rest) for ``k`` trajectories."""
        z = np.zeros((self.n, int(k)))
        return PlantState(v=z, q=z.copy(), a_free=z.copy())

    def energy(self, state: PlantState) -> np.ndarray:
        """:func:`mechanical_energy` of every column of ``state``, (k,), J."""
        return mechanical_energy(self._M, self._K, state.v, state.q)

    def sample(self, state: PlantState) -> np.ndarray:
        """The sampled state ``x = (v, q)``, (2n, k), ordered as the descriptor model (48)."""
        return np.vstack([state.v, state.q])

    # -- time stepping --------------------------------------------------------------------
    def step(self, state: PlantState, U: np.ndarray) -> PlantState:
        """Advance every column by one control period with the input ``U`` held.

        Parameters
        ----------
        state : PlantState
            ``k`` columns.
        U : (m,) or (m, k) float, N
            Input ``u = λ − λ0`` held over the period.

        Returns
        -------
        PlantState
            The state one period ``h`` later (``substeps`` solves with ``S_α``), arrays in
            Fortran order. With threads the columns are cut by :meth:`column_split`.
        """
        U = as_columns(U, self.m, "U")
        k = state.k
        if U.shape[1] != k:
            if U.shape[1] == 1:
                U = np.repeat(U, k, axis=1)
            else:
                raise InputError(f"plant step: the state has {k} columns, U has {U.shape[1]}")
        force = np.asfortranarray(self._Ht @ U)
        ZU = self._Z @ U
        # working copies, advanced in place (column slices of Fortran arrays are contiguous)
        v = np.array(state.v, dtype=float, order="F")
        q = np.array(state.q, dtype=float, order="F")
        a = np.array(state.a_free, dtype=float, order="F")
        a += ZU  # add the acceleration jump of the new held input
        blocks = self.column_split(k)
        pool = self._executor() if len(blocks) > 1 else None
        # each slice runs its whole substep loop (one slice: in the calling thread)
        _run_blocks(pool, lambda b: self._advance(v[:, b], q[:, b], a[:, b], force[:, b]), blocks)
        self.n_solves += self.substeps * len(blocks)
        a -= ZU
        return PlantState(v=v, q=q, a_free=a)

    def _rhs(self, v: np.ndarray, q: np.ndarray, a: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The right-hand side of the substep solve for one column slice, (n, k_b) F order."""
        if self._ray_coef is not None:  # f − K w̃ (module notes)
            w_v, w_a = self._ray_coef[:2]
            w = w_v * v
            w += q
            w += w_a * a
            kw = _spmm(self._K, w)
            return np.subtract(f, kw, out=kw)
        c_v, c_qv, c_qa = self._pred
        w_d = c_v * a
        w_d += v
        w_k = c_qv * v
        w_k += q
        w_k += c_qa * a
        rhs = f - _spmm(self._M, self.alpha_m * a)
        rhs -= _spmm(self._D, w_d)
        rhs -= _spmm(self._K, w_k)
        return rhs

    def _update(self, v: np.ndarray, q: np.ndarray, a: np.ndarray, s: np.ndarray) -> None:
        """``(v, q, a) ← (v⁺, q⁺, a⁺)`` in place from the solve ``s = S_α⁻¹ rhs``."""
        if self._ray_coef is not None:  # a⁺ = s − p/c_M
            r_v, r_a = self._ray_coef[2:]
            a_new = r_v * v
            a_new += r_a * a
            np.subtract(s, a_new, out=a_new)
        else:
            a_new = s
        dt, e_a, e_n, g_a, g_n = self._upd
        q += dt * v
        q += e_a * a
        q += e_n * a_new
        v += g_a * a
        v += g_n * a_new
        a[...] = a_new

    def _solve(self, rhs: np.ndarray) -> np.ndarray:
        return np.asfortranarray(self._S_factor.solve(rhs)).reshape(rhs.shape)

    def _advance(self, v: np.ndarray, q: np.ndarray, a: np.ndarray, f: np.ndarray) -> None:
        """All substeps of one period on one column slice, in place."""
        for _ in range(self.substeps):
            self._update(v, q, a, self._solve(self._rhs(v, q, a, f)))

    def iterate(self, x0: np.ndarray, inputs: np.ndarray) -> Iterator[np.ndarray]:
        """Yield the sampled states ``x_0, x_1, …, x_T`` one period at a time.

        Memory stays ``O(n k)``: use it to reduce each sample on the fly (stage ``bound``).

        Parameters
        ----------
        x0 : (2n,) or (2n, k) float
        inputs : (T, m, k) float, N (a (T, m) array is one trajectory)

        Yields
        ------
        x : (2n, k) float
        """
        return sampled_states(self, x0, inputs, "plant")

    def simulate(
        self,
        x0: np.ndarray,
        inputs: np.ndarray,
        progress: Callable[[str, float], None] | None = None,
    ) -> np.ndarray:
        """Simulate ``k`` trajectories, sampled every ``h``.

        Parameters
        ----------
        x0 : (2n,) or (2n, k) float
            Initial sampled states (a consistent acceleration is computed); one column is
            shared by all trajectories.
        inputs : (T, m, k) float, N
            Held inputs ``u_0 … u_{T−1}`` (a (T, m) array is one trajectory).
        progress : callable(str, float) or None

        Returns
        -------
        states : (T+1, 2n, k) float
            ``states[0] = x0``; ``states[t]`` is ``x`` at ``t h``.
        """
        U = self._check_inputs(inputs)
        T = U.shape[0]
        out = np.empty((T + 1, self.nx, U.shape[2]))
        for t, x in enumerate(self.iterate(x0, U)):
            out[t] = x
            if progress is not None and t > 0 and (t % PROGRESS_EVERY == 0 or t == T):
                progress("accurate plant", t / T)
        return out

    def _check_inputs(self, inputs: np.ndarray) -> np.ndarray:
        return input_columns(inputs, self.m, "plant")

    # -- the linear one-period map --------------------------------------------------------
    def period_map(self, z: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """``z⁺ = Φ z + Γ u`` on the internal state vector ``z = (v, q, ã)``.

        Exactly linear in ``(z, u)`` (one control period of :meth:`step`).

        Parameters
        ----------
        z : (3n,) or (3n, k) float
        u : (m,) or (m, k) float or None (zero input)

        Returns
        -------
        array of the shape of ``z``
        """
        z = np.asarray(z, dtype=float)
        vec = z.ndim == 1
        state = PlantState.from_vector(z, self.n)
        if u is None:
            u = np.zeros((self.m, state.k))
        out = self.step(state, u).to_vector()
        return out[:, 0] if vec else out

    def period_operator(self) -> spla.LinearOperator:
        """``Φ`` as a (3n, 3n) LinearOperator (for a sparse eigen-solver on the loop)."""
        N = self.n_internal
        return spla.LinearOperator(
            (N, N),
            matvec=lambda z: self.period_map(np.asarray(z).reshape(-1)),
            matmat=lambda Z: self.period_map(np.asarray(Z)),
            dtype=float,
        )

    def period_input_matrix(self) -> np.ndarray:
        """``Γ``, (3n, m): the period map of the rest state under unit inputs (cached)."""
        if self._Gamma is None:
            self._Gamma = self.period_map(np.zeros((self.n_internal, self.m)), np.eye(self.m))
        return self._Gamma.copy()

    # -- what the checks built on the plant ask of it --------------------------------------
    def output_rows(self) -> None:
        """None: the plant carries no output rows (pass the mechanical model's ``C_m``, ``C_t``)."""
        return None

    def impulse_prefix(self, markov: np.ndarray, energy: np.ndarray, state: PlantState) -> ImpulsePrefix:
        """The impulse response computed on this plant, to be continued by stage ``simulate``.

        Parameters
        ----------
        markov : (J, p, m) float
            Outputs ``[C_m q; C_t q; W_rᵀ x]`` ``j = 1 … J`` periods after a unit pulse.
        energy : (J, m) float, J
        state : PlantState
            ``m`` columns, the state after ``J`` periods.

        Returns
        -------
        ImpulsePrefix
            Tagged with this plant's ``substeps`` and ``ρ∞``.
        """
        return ImpulsePrefix(markov=markov, energy=energy, state=state, substeps=self.substeps,
                             rho_inf=self.rho_inf)

    def sampling_matrix(self) -> sp.csr_matrix:
        """Selection ``P = [I_2n, 0]``, (2n, 3n) sparse: the sampled state ``x = P z``."""
        return sp.hstack([sp.identity(self.nx, format="csr"), sp.csr_matrix((self.nx, self.n))], format="csr")
