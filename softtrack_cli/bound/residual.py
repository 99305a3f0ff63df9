"""The modelling error of the reduced model, measured on full-order trajectories (§4).

Method.md §4, (4)–(7), (57)–(58). The exact reduced dynamics carry the neglected state,
``x_r⁺ = A_r x_r + B_r u + ρ`` with ``ρ = W_rᵀ A V̄_r x̄_r`` (3); ``ρ`` is measured without
``V̄_r`` from full-order trajectories ::

    ρ_k = x_{r,k+1} − A_r x_{r,k} − B_r u_k,     x_{r,k} = W_rᵀ x_k                     (7)

and split along ``B_r`` and an orthonormal complement ``B_r⊥`` (``B_r⊥ᵀB_r = 0``,
``B_r⊥ᵀB_r⊥ = I``) ::

    ρ = B_r d_u + B_r⊥ ε,    d_u = (B_rᵀB_r)⁻¹B_rᵀ ρ,    ε = B_r⊥ᵀ ρ                    (4), (6)

``η = max_k ‖ε_k‖`` over the workspace sweep, with ``max ‖x_k‖``, ``max ‖x_{r,k}‖`` (57) and
the workspace level ``c`` (Section V-D). ``‖ε‖`` does not depend on which orthonormal
complement is taken (two differ by an orthogonal (r−m)×(r−m) factor).

Because ``η`` only sees what the reduced *dynamics* miss (an invariant subspace gives
``η = 0``), the output reconstruction error ``max_k ‖C x_k − C_r x_{r,k}‖`` (absolute and
relative to ``max_k ‖C x_k‖``) is reported beside it, for the measured and tracked outputs.

Memory and cost. Only ``x_r`` (r per sample), the outputs and ``‖x‖`` are kept.
:func:`simulate_projected` has two exact ways to get them:

- ``"direct"``: simulate the k trajectories (in batches sized to a memory budget, reduced
  sample by sample as the simulator iterates: their full states are never stored);
  cost ``T`` periods with k right-hand sides per solve.
- ``"impulse"`` (from rest): the plant is linear and time-invariant, so with the impulse
  response ``X_i`` (2n × m, the state ``i + 1`` periods after a unit input at ``t = 0``) every
  trajectory is the convolution ``x_t = Σ_{j<t} X_{t−1−j} u_j``. One simulation with m
  columns gives ``W_rᵀX_i`` and ``C X_i``, and all k trajectories follow by convolution of
  small matrices; ``‖x_t‖² = w_tᵀ (𝒳ᵀ𝒳) w_t`` with ``𝒳 = [X_0 … X_{T−1}]`` and the stacked past
  inputs ``w_t``, evaluated through an eigen-factor of the mT × mT Gram matrix and an FFT
  convolution. Cost: T periods with m right-hand sides instead of k (16× fewer for the
  default sweep), memory ``2n·m·T`` floats for 𝒳.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import LEVEL_MARGIN
from ..errors import DesignImpossibleError, InputError, ParameterError
from ..reduction.types import ReducedModel
from ..model.plant import ImpulsePrefix
from ..model.simulator import Simulator

#: B_r counts as rank-deficient when σ_min(B_r)/σ_max(B_r) is below this: projected input
#: matrices that lose rank exactly (modal truncation with backward Euler, r < 2m) come out
#: at 1e-15–1e-13; a genuine but weak direction is far above.
B_RANK_RTOL: float = 1e-9

#: Memory the full-order simulation may hold at once (bytes): the impulse response 𝒳
#: (2n·m·T·8) or a batch's work arrays (:data:`STREAM_WORK_ARRAYS`).
MEMORY_BUDGET_BYTES: int = 512 * 2**20

#: Work arrays a plant holds per trajectory column while it iterates, in units of n floats
#: (v, q, ã, the right-hand side, predictors, the sampled x): used to size batches.
STREAM_WORK_ARRAYS: int = 12

#: Eigenvalues of the impulse-response Gram matrix 𝒳ᵀ𝒳 below this fraction of the largest
#: are rounding noise (its entries carry errors of ~1e-16 λ_max) and are dropped when ‖x_t‖ is
#: evaluated from it; this changes ‖x_t‖² by at most 1e-13 λ_max ‖w_t‖².
GRAM_EIG_RTOL: float = 1e-13

#: Trajectories per FFT block when ‖x_t‖ is evaluated by convolution (bounds the memory of
#: the (2T, rank, block) transform).
NORM_FFT_BLOCK: int = 8

SIMULATION_METHODS = ("auto", "direct", "impulse")

#: The ‖ε_k‖ time series kept for plots is max-pooled to at most this many points per
#: trajectory (max-pooling keeps every peak, so the plotted maximum is η).
MAX_SERIES_POINTS: int = 2000

__all__ = [
    "ProjectedTrajectories",
    "ModellingErrorBound",
    "project_states",
    "simulate_projected",
    "complement_basis",
    "residual_sequence",
    "split_residual",
    "modelling_error_bound",
]


@dataclass(frozen=True, eq=False)
class ProjectedTrajectories:
    """Full-order trajectories reduced to what stage ``bound`` needs.

    Attributes
    ----------
    reduced_states : (T+1, r, k) float
        ``x_{r,t} = W_rᵀ x_t``.
    inputs : (T, m, k) float, N
        ``u_t``.
    state_norm : (T+1, k) float
        ``‖x_t‖`` (mixed m/s and m, as in (57)).
    measured : (T+1, p_m, k) float
        ``C_m q_t`` of the full model (m for marker rows).
    tracked : (T+1, p_t, k) float
        ``C_t q_t`` of the full model.
    h : float, s
    impulse : ImpulsePrefix or None
        Method ``"impulse"`` on a plant that can be stepped (the accurate plant): the impulse
        response it superposed, its energies and the plant state after ``T`` periods, so
        that stage ``simulate`` continues it instead of recomputing it. None otherwise.
    """

    reduced_states: np.ndarray
    inputs: np.ndarray
    state_norm: np.ndarray
    measured: np.ndarray
    tracked: np.ndarray
    h: float
    impulse: ImpulsePrefix | None = None

    @property
    def n_steps(self) -> int:
        """``T``."""
        return self.inputs.shape[0]

    @property
    def k(self) -> int:
        """Number of trajectories."""
        return self.inputs.shape[2]


def _check_inputs(inputs: np.ndarray, m: int) -> np.ndarray:
    U = np.asarray(inputs, dtype=float)
    if U.ndim == 2:
        U = U[:, :, None]
    if U.ndim != 3 or U.shape[1] != m:
        raise InputError(f"bound: inputs must have shape (T, m={m}, k), got {np.shape(inputs)}")
    if U.shape[0] < 1 or U.shape[2] < 1:
        raise InputError(f"bound: inputs have no steps or no trajectories (shape {U.shape})")
    return U


def _output_rows(C, n: int, p_reduced: int, name: str) -> sp.csr_matrix:
    C = sp.csr_matrix(C, dtype=float)
    if C.shape[1] != n:
        raise InputError(f"bound: {name} acts on q and must have n = {n} columns, got {C.shape}")
    if C.shape[0] != p_reduced:
        raise InputError(
            f"bound: {name} has {C.shape[0]} rows but the reduced model's {name} has {p_reduced}"
        )
    return C


class _Projector:
    """Accumulates x_r, outputs and ‖x‖ sample by sample (columns ``cols``)."""

    def __init__(self, reduced: ReducedModel, C_m, C_t, T: int, k: int) -> None:
        self.Wt = np.ascontiguousarray(np.asarray(reduced.W, dtype=float).T)
        self.nx = self.Wt.shape[1]
        if self.nx % 2:
            raise InputError(f"bound: the reduced model's W has {self.nx} rows; the state x = (v, q) has 2n")
        self.n = self.nx // 2
        self.C_m = _output_rows(C_m, self.n, reduced.C_m.shape[0], "C_m")
        self.C_t = _output_rows(C_t, self.n, reduced.C_t.shape[0], "C_t")
        r = reduced.r
        self.xr = np.empty((T + 1, r, k))
        self.norm = np.empty((T + 1, k))
        self.ym = np.empty((T + 1, self.C_m.shape[0], k))
        self.yt = np.empty((T + 1, self.C_t.shape[0], k))

    def add(self, t: int, cols: slice, x: np.ndarray) -> None:
        if x.shape[0] != self.nx:
            raise InputError(f"bound: a simulated state has {x.shape[0]} rows, W has {self.nx}")
        self.xr[t, :, cols] = self.Wt @ x
        self.norm[t, cols] = np.linalg.norm(x, axis=0)
        q = x[self.n :]
        self.ym[t, :, cols] = self.C_m @ q
        self.yt[t, :, cols] = self.C_t @ q


def project_states(
    states: np.ndarray,
    inputs: np.ndarray,
    reduced: ReducedModel,
    C_m: sp.spmatrix | np.ndarray,
    C_t: sp.spmatrix | np.ndarray,
) -> ProjectedTrajectories:
    """Reduce stored full-order trajectories.

    Parameters
    ----------
    states : (T+1, 2n, k) float
        Full states ``x_t = (v_t, q_t)`` at the samples.
    inputs : (T, m, k) float, N
    reduced : ReducedModel
        Supplies ``W_r`` (x_r = W_rᵀx) and the output row counts.
    C_m, C_t : (p_m, n), (p_t, n) sparse or dense
        Full-order measured / tracked output rows acting on ``q`` (the same rows as
        ``reduced.C_m``, ``reduced.C_t``).

    Returns
    -------
    ProjectedTrajectories
    """
    U = _check_inputs(inputs, reduced.m)
    X = np.asarray(states, dtype=float)
    if X.ndim == 2:
        X = X[:, :, None]
    T, k = U.shape[0], U.shape[2]
    if X.shape[0] != T + 1 or X.shape[2] != k:
        raise InputError(f"bound: states must have shape (T+1={T + 1}, 2n, k={k}), got {np.shape(states)}")
    proj = _Projector(reduced, C_m, C_t, T, k)
    for t in range(T + 1):
        proj.add(t, slice(0, k), X[t])
    return ProjectedTrajectories(proj.xr, U, proj.norm, proj.ym, proj.yt, float(reduced.h))


def simulate_projected(
    simulator: Simulator,
    inputs: np.ndarray,
    reduced: ReducedModel,
    C_m: sp.spmatrix | np.ndarray,
    C_t: sp.spmatrix | np.ndarray,
    *,
    x0: np.ndarray | None = None,
    method: str = "auto",
    batch_size: int | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> ProjectedTrajectories:
    """Simulate the full-order model and keep only ``x_r``, outputs and ``‖x‖``.

    Parameters
    ----------
    simulator : Simulator
        :class:`~softtrack_cli.model.plant.AccuratePlant` (which stage ``bound`` uses,
        method.md §8) or the design model
        :class:`~softtrack_cli.model.descriptor.DiscreteSystem`. Its sampled states are
        reduced as :meth:`~softtrack_cli.model.simulator.Simulator.iterate` produces them,
        never stored.
    inputs : (T, m, k) float, N
    reduced : ReducedModel
    C_m, C_t : (p_m, n), (p_t, n)
        Full-order output rows on ``q``.
    x0 : (2n, k) float or None
        Initial states; default rest (zero).
    method : {"auto", "direct", "impulse"}
        See the module notes. ``"impulse"`` needs a start from rest and a linear
        time-invariant simulator (the plant and the design model both are) and holds
        ``2n·m·T`` floats; ``"auto"`` takes it when the start is at rest, ``k > m`` and that
        fits ``MEMORY_BUDGET_BYTES``, else ``"direct"``.
    batch_size : int or None
        ``"direct"`` only: trajectories simulated together (they share each sparse solve).
        Default: all of them, or as many as fit ``MEMORY_BUDGET_BYTES``.
    progress : callable(str, float) or None

    Returns
    -------
    ProjectedTrajectories
    """
    U = _check_inputs(inputs, reduced.m)
    T, m, k = U.shape
    nx = int(simulator.nx)
    proj = _Projector(reduced, C_m, C_t, T, k)
    if proj.nx != nx:
        raise InputError(f"bound: the simulator has 2n = {nx} states, the reduced model's W has {proj.nx} rows")
    if method not in SIMULATION_METHODS:
        raise ParameterError("method", f"must be one of {SIMULATION_METHODS}, got {method!r}")
    at_rest = x0 is None or not np.any(x0)
    impulse_bytes = nx * m * T * 8
    if method == "auto":
        method = "impulse" if (at_rest and k > m and impulse_bytes <= MEMORY_BUDGET_BYTES) else "direct"
    if method == "impulse":
        if not at_rest:
            raise ParameterError("method", "'impulse' simulates from rest; give x0 = None or use 'direct'")
        prefix = _impulse_projection(simulator, U, proj, progress)
        return ProjectedTrajectories(proj.xr, U, proj.norm, proj.ym, proj.yt, float(reduced.h), impulse=prefix)
    if x0 is None:
        X0 = np.zeros((nx, k))
    else:
        X0 = np.asarray(x0, dtype=float).reshape(nx, -1)
        if X0.shape[1] == 1 and k > 1:
            X0 = np.repeat(X0, k, axis=1)
        if X0.shape[1] != k:
            raise InputError(f"bound: x0 has {X0.shape[1]} columns, inputs have {k} trajectories")
    if batch_size is None:
        per_column = STREAM_WORK_ARRAYS * nx // 2 * 8
        batch_size = max(1, min(k, MEMORY_BUDGET_BYTES // max(per_column, 1)))
    elif isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
        raise ParameterError("batch_size", f"must be an integer ≥ 1, got {batch_size!r}")
    batch_size = int(batch_size)
    done = 0
    for j0 in range(0, k, batch_size):
        cols = slice(j0, min(k, j0 + batch_size))
        kb = cols.stop - cols.start
        for t, x in enumerate(simulator.iterate(X0[:, cols], U[:, :, cols])):
            proj.add(t, cols, np.asarray(x).reshape(nx, kb))
            if progress is not None and t % 50 == 0:
                progress("bound: full-order simulation", (done + kb * t / (T + 1)) / k)
        done += kb
        if progress is not None:
            progress("bound: full-order simulation", done / k)
    return ProjectedTrajectories(proj.xr, U, proj.norm, proj.ym, proj.yt, float(reduced.h))


def _impulse_projection(simulator: Simulator, U: np.ndarray, proj: _Projector,
                        progress) -> ImpulsePrefix | None:
    """Fill ``proj`` for trajectories from rest by convolution with the impulse response.

    Returns the response as the simulator's
    :meth:`~softtrack_cli.model.simulator.Simulator.impulse_prefix` (an
    :class:`ImpulsePrefix` for the accurate plant, None for the design model).
    """
    T, m, k = U.shape
    nx, n = proj.nx, proj.n
    pulses = np.zeros((T, m, m))
    pulses[0] = np.eye(m)
    Xall = np.empty((nx, T, m))  # 𝒳, column block i = X_i (state i+1 periods after the pulse)
    state = simulator.zero_state(m)
    energy = np.empty((T, m))
    for t in range(T):
        state = simulator.step(state, pulses[t])
        Xall[:, t] = simulator.sample(state)
        energy[t] = simulator.energy(state)
        if progress is not None and t % 25 == 0:
            progress("bound: impulse response", t / T)
    # Markov parameters of x_r and of the outputs: (T, r, m), (T, p, m)
    Xr = np.einsum("ij,jtm->tim", proj.Wt, Xall)
    flat = Xall.reshape(nx, T * m)
    Ym = np.asarray(proj.C_m @ flat[n:]).reshape(-1, T, m).transpose(1, 0, 2)
    Yt = np.asarray(proj.C_t @ flat[n:]).reshape(-1, T, m).transpose(1, 0, 2)
    markov = np.concatenate([Xr, Ym, Yt], axis=1)  # (T, c, m)
    out = np.zeros((T + 1, markov.shape[1], k))
    for lag in range(T):  # x_t = Σ_{j<t} X_{t−1−j} u_j, exactly as a time-domain sum
        out[lag + 1 :] += np.matmul(markov[lag], U[: T - lag])
    r, pm = Xr.shape[1], Ym.shape[1]
    proj.xr[:] = out[:, :r]
    proj.ym[:] = out[:, r : r + pm]
    proj.yt[:] = out[:, r + pm :]
    # ‖x_t‖² = w_tᵀ G w_t, G = 𝒳ᵀ𝒳 = L Lᵀ: ‖x_t‖ = ‖Σ_j L_{t−1−j}ᵀ u_j‖ (an FFT convolution)
    gram = flat.T @ flat
    del Xall, flat
    lam, vecs = np.linalg.eigh(gram)
    keep = lam > GRAM_EIG_RTOL * max(lam[-1], 0.0)
    L = (vecs[:, keep] * np.sqrt(lam[keep])).reshape(T, m, -1).transpose(0, 2, 1)  # (T, ρ, m)
    nfft = 2 * T
    Lf = np.fft.rfft(L, n=nfft, axis=0)
    proj.norm[0] = 0.0
    for j0 in range(0, k, NORM_FFT_BLOCK):
        cols = slice(j0, min(k, j0 + NORM_FFT_BLOCK))
        Uf = np.fft.rfft(U[:, :, cols], n=nfft, axis=0)
        z = np.fft.irfft(np.matmul(Lf, Uf), n=nfft, axis=0)[:T]
        proj.norm[1:, cols] = np.linalg.norm(z, axis=1)
    if progress is not None:
        progress("bound: impulse response", 1.0)
    # the rows of ImpulseResponsePlant: [C_m q; C_t q; W_rᵀ x]
    return simulator.impulse_prefix(np.concatenate([Ym, Yt, Xr], axis=1), energy, state)


def complement_basis(B_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An orthonormal complement ``B_r⊥`` of the reduced input matrix (4).

    Parameters
    ----------
    B_r : (r, m) float

    Returns
    -------
    B_perp : (r, r − m) float
        ``B_perpᵀ B_r = 0``, ``B_perpᵀ B_perp = I`` (``scipy.linalg.null_space(B_rᵀ)``).
    singular_values : (m,) float
        Of ``B_r``, descending.

    Raises
    ------
    DesignImpossibleError
        ``r ≤ m`` (no complement exists) or ``B_r`` without full column rank (the split (4)
        is not unique); the message gives the singular values.
    """
    B = np.asarray(B_r, dtype=float)
    if B.ndim != 2:
        raise InputError(f"bound: B_r must be a 2-D (r, m) array, got shape {B.shape}")
    r, m = B.shape
    sv = np.linalg.svd(B, compute_uv=False) if B.size else np.zeros(0)
    if r <= m:
        raise DesignImpossibleError(
            f"bound: the split (4) ρ = B_r d_u + B_r⊥ ε needs r > m, got r = {r}, m = {m} cables: "
            f"B_r⊥ ∈ R^(r×(r−m)) does not exist; raise the reduced order above {m}"
        )
    if sv.size == 0 or sv[0] == 0.0 or sv[-1] / sv[0] < B_RANK_RTOL:
        raise DesignImpossibleError(
            f"bound: B_r ({r}×{m}) loses rank: singular values {np.array2string(sv, precision=3)} "
            f"(σ_min/σ_max below {B_RANK_RTOL:g}), so d_u of (4) is not defined. Modal truncation of "
            f"the backward-Euler model has rank B_r ≤ r/2 and needs r ≥ 2m = {2 * m} (method.md §3)"
        )
    B_perp = sla.null_space(B.T, rcond=B_RANK_RTOL)
    if B_perp.shape[1] != r - m:  # pragma: no cover - guarded by the rank test above
        raise DesignImpossibleError(f"bound: the complement of B_r has {B_perp.shape[1]} columns, expected {r - m}")
    return B_perp, sv


def residual_sequence(reduced_states: np.ndarray, inputs: np.ndarray, A_r: np.ndarray, B_r: np.ndarray) -> np.ndarray:
    """``ρ_t = x_{r,t+1} − A_r x_{r,t} − B_r u_t`` (7).

    Parameters
    ----------
    reduced_states : (T+1, r, k) float
    inputs : (T, m, k) float, N
    A_r : (r, r) float
    B_r : (r, m) float

    Returns
    -------
    rho : (T, r, k) float
    """
    Xr = np.asarray(reduced_states, dtype=float)
    U = np.asarray(inputs, dtype=float)
    return Xr[1:] - np.einsum("ij,tjk->tik", A_r, Xr[:-1]) - np.einsum("ij,tjk->tik", B_r, U)


def split_residual(rho: np.ndarray, B_r: np.ndarray, B_perp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The split ``ρ = B_r d_u + B_r⊥ ε`` (4), (6).

    Parameters
    ----------
    rho : (T, r, k) float
    B_r : (r, m) float, full column rank
    B_perp : (r, r − m) float, orthonormal, ``B_perpᵀ B_r = 0``

    Returns
    -------
    d_u : (T, m, k) float, N
        ``(B_rᵀB_r)⁻¹B_rᵀ ρ`` (least squares through a QR of ``B_r``).
    eps : (T, r − m, k) float
        ``B_r⊥ᵀ ρ``.
    """
    Q, R = np.linalg.qr(np.asarray(B_r, dtype=float))
    d_u = sla.solve_triangular(R, np.einsum("ij,tjk->tik", Q.T, rho).transpose(1, 0, 2).reshape(R.shape[0], -1))
    d_u = d_u.reshape(R.shape[0], rho.shape[0], rho.shape[2]).transpose(1, 0, 2)
    eps = np.einsum("ji,tjk->tik", B_perp, rho)
    return d_u, eps


def _max_pool(series: np.ndarray, max_points: int) -> tuple[np.ndarray, int]:
    """Max-pool the time axis (axis 0) of a (T, k) array to at most ``max_points`` rows."""
    T = series.shape[0]
    factor = max(1, -(-T // max_points))
    if factor == 1:
        return series.copy(), 1
    pad = (-T) % factor
    padded = np.concatenate([series, np.full((pad,) + series.shape[1:], -np.inf)]) if pad else series
    return padded.reshape(-1, factor, *series.shape[1:]).max(axis=1), factor


@dataclass(frozen=True, eq=False)
class ModellingErrorBound:
    """What stage ``bound`` measured (method.md §4, (4)–(7), (57)–(58)).

    Attributes
    ----------
    eta : float
        ``η = max_k ‖ε_k‖`` over all samples and trajectories (6), in units of ``x_r``.
    eta_location : tuple of int
        ``(t, j)``: step and trajectory where ``η`` is reached.
    max_state_norm : float
        ``max ‖x_k‖`` (57), full state (m/s and m).
    max_reduced_state_norm : float
        ``max ‖x_{r,k}‖`` (57).
    workspace_level : float
        ``c = level_margin · max ‖x_{r,k}‖²``: every sampled state has ``‖x_r‖² ≤ c``, and
        ``ε ≤ η`` was measured there (Section V-D). Stage ``certify`` asks its manifold
        bound (41) to be strictly below ``c``.
    level_margin : float
        In (0, 1]; 1 (the default) takes exactly the sampled maximum. Values below 1 are
        more conservative; above 1 would claim ``ε ≤ η`` where nothing was sampled.
    residual_max : float
        ``max ‖ρ_k‖`` (7).
    d_u_max, d_u_rms : (m,) float, N
        Per cable, ``max_k |d_u,k|`` and the RMS over all samples of ``d_u`` (4).
    d_u_norm_max : float, N
        ``max_k ‖d_u,k‖``.
    d_u_variation_max, d_u_variation_rms : (m,) float, N
        The same for the variation ``d_u,k+1 − d_u,k`` (what the integrator chain of the
        observer (12) has to follow).
    measured_error_abs, tracked_error_abs : float
        ``max_k ‖C x_k − C_r x_{r,k}‖`` for the measured / tracked outputs (m for markers).
    measured_error_rel, tracked_error_rel : float
        The same divided by ``max_k ‖C x_k‖`` (nan when the outputs stay zero).
    measured_max, tracked_max : float
        ``max_k ‖C x_k‖``.
    complement : (r, r − m) float
        ``B_r⊥`` used for ``ε`` (``‖ε‖`` does not depend on the choice).
    b_singular_values : (m,) float
        Singular values of ``B_r``.
    eps_norm_series : (T', k) float
        ``‖ε_k‖`` per trajectory, max-pooled over windows of ``series_decimation`` steps
        (``T' = ceil(T / series_decimation)``), for plots.
    series_time : (T',) float, s
        Start time of each window.
    series_decimation : int
    n_steps, n_trajectories : int
    h : float, s
    info : dict
    """

    eta: float
    eta_location: tuple[int, int]
    max_state_norm: float
    max_reduced_state_norm: float
    workspace_level: float
    level_margin: float
    residual_max: float
    d_u_max: np.ndarray
    d_u_rms: np.ndarray
    d_u_norm_max: float
    d_u_variation_max: np.ndarray
    d_u_variation_rms: np.ndarray
    measured_error_abs: float
    measured_error_rel: float
    tracked_error_abs: float
    tracked_error_rel: float
    measured_max: float
    tracked_max: float
    complement: np.ndarray
    b_singular_values: np.ndarray
    eps_norm_series: np.ndarray
    series_time: np.ndarray
    series_decimation: int
    n_steps: int
    n_trajectories: int
    h: float
    info: dict = field(default_factory=dict)


def _output_error(full: np.ndarray, C_r: np.ndarray, Xr: np.ndarray) -> tuple[float, float, float]:
    approx = np.einsum("ij,tjk->tik", np.asarray(C_r, dtype=float), Xr)
    err = float(np.linalg.norm(full - approx, axis=1).max()) if full.shape[1] else 0.0
    top = float(np.linalg.norm(full, axis=1).max()) if full.shape[1] else 0.0
    return err, (err / top if top > 0 else float("nan")), top


def modelling_error_bound(
    projected: ProjectedTrajectories,
    reduced: ReducedModel,
    *,
    level_margin: float = LEVEL_MARGIN,
    max_series_points: int = MAX_SERIES_POINTS,
) -> ModellingErrorBound:
    """``η``, the workspace level and the error statistics from projected trajectories.

    Parameters
    ----------
    projected : ProjectedTrajectories
        From :func:`simulate_projected` (the accurate plant, method.md §8) or
        :func:`project_states`.
    reduced : ReducedModel
        ``A_r``, ``B_r``, ``C_m``, ``C_t`` (the same ``W_r`` that produced ``projected``).
    level_margin : float in (0, 1]
        ``c = level_margin · max ‖x_r‖²``.
    max_series_points : int ≥ 1
        Length cap of the plotted ``‖ε_k‖`` series.

    Returns
    -------
    ModellingErrorBound

    Raises
    ------
    DesignImpossibleError
        ``r ≤ m`` or a rank-deficient ``B_r`` (see :func:`complement_basis`).
    ParameterError
        ``level_margin`` outside (0, 1], ``max_series_points`` < 1.
    """
    if not (np.isfinite(level_margin) and 0.0 < level_margin <= 1.0):
        raise ParameterError("level_margin", f"must lie in (0, 1], got {level_margin!r}")
    if isinstance(max_series_points, bool) or int(max_series_points) != max_series_points or max_series_points < 1:
        raise ParameterError("max_series_points", f"must be an integer ≥ 1, got {max_series_points!r}")
    Xr, U = projected.reduced_states, projected.inputs
    if Xr.shape[1] != reduced.r or U.shape[1] != reduced.m:
        raise InputError(
            f"bound: projected trajectories have r = {Xr.shape[1]}, m = {U.shape[1]}; the reduced model "
            f"has r = {reduced.r}, m = {reduced.m}"
        )
    B_perp, sv = complement_basis(reduced.B)
    rho = residual_sequence(Xr, U, reduced.A, reduced.B)
    d_u, eps = split_residual(rho, reduced.B, B_perp)
    eps_norm = np.linalg.norm(eps, axis=1)  # (T, k)
    t_max, j_max = np.unravel_index(int(np.argmax(eps_norm)), eps_norm.shape)
    xr_norm_sq = np.einsum("tik,tik->tk", Xr, Xr)
    max_xr_sq = float(xr_norm_sq.max())
    d_var = np.diff(d_u, axis=0)
    rms = lambda a: np.sqrt(np.mean(a * a, axis=(0, 2))) if a.shape[0] else np.zeros(a.shape[1])  # noqa: E731
    amax = lambda a: np.abs(a).max(axis=(0, 2)) if a.shape[0] else np.zeros(a.shape[1])  # noqa: E731
    me, me_rel, m_top = _output_error(projected.measured, reduced.C_m, Xr)
    te, te_rel, t_top = _output_error(projected.tracked, reduced.C_t, Xr)
    series, factor = _max_pool(eps_norm, int(max_series_points))
    T = U.shape[0]
    return ModellingErrorBound(
        eta=float(eps_norm[t_max, j_max]),
        eta_location=(int(t_max), int(j_max)),
        max_state_norm=float(projected.state_norm.max()),
        max_reduced_state_norm=float(np.sqrt(max_xr_sq)),
        workspace_level=float(level_margin * max_xr_sq),
        level_margin=float(level_margin),
        residual_max=float(np.linalg.norm(rho, axis=1).max()),
        d_u_max=amax(d_u),
        d_u_rms=rms(d_u),
        d_u_norm_max=float(np.linalg.norm(d_u, axis=1).max()),
        d_u_variation_max=amax(d_var),
        d_u_variation_rms=rms(d_var),
        measured_error_abs=me,
        measured_error_rel=me_rel,
        tracked_error_abs=te,
        tracked_error_rel=te_rel,
        measured_max=m_top,
        tracked_max=t_top,
        complement=B_perp,
        b_singular_values=sv,
        eps_norm_series=series,
        series_time=projected.h * factor * np.arange(series.shape[0]),
        series_decimation=factor,
        n_steps=T,
        n_trajectories=U.shape[2],
        h=float(projected.h),
        info={"reduced_method": reduced.method, "reduced_design": reduced.design, "r": reduced.r, "m": reduced.m},
    )
