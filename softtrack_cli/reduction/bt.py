"""Balanced truncation of the backward-Euler descriptor model (method.md §3).

The discrete model ``E x⁺ = F x + G u``, ``y = C x`` of method.md §2 has the Gramians of its
state-space form ``A = E⁻¹F``, ``B = E⁻¹G`` (method.md §3, Stein equations) ::

    A P Aᵀ − P + B Bᵀ = 0,          Aᵀ Q A − Q + Cᵀ C = 0.

In descriptor form ``P`` solves ``F P Fᵀ − E P Eᵀ + G Gᵀ = 0`` and ``Q = Eᵀ Y E`` with
``Fᵀ Y F − Eᵀ Y E + Cᵀ C = 0``. Neither is formed: both are computed as low-rank factors
``P ≈ Z Zᵀ``, ``Y ≈ L Lᵀ`` (so ``Q ≈ R Rᵀ`` with ``R = Eᵀ L``) by low-rank ADI.

Cayley transform. The Stein equation of the pair ``(F, E)`` is, exactly, twice the
continuous Lyapunov equation of the triple ``(Ã, Ẽ, B̃) = (F − E, F + E, √2 G)`` ::

    Ã P Ẽᵀ + Ẽ P Ãᵀ + B̃ B̃ᵀ = 2 (F P Fᵀ − E P Eᵀ + G Gᵀ),

and its spectrum is ``λ_c = (λ − 1)/(λ + 1)`` of the discrete eigenvalues ``λ``. For the
backward-Euler model ``λ = 1/(1 − h s)`` of the continuous eigenvalues ``s``, so
``λ_c = h s / (2 − h s)`` lies in the disc of diameter ``[−1, 0]``: slow modes near 0,
stiff modes near −1.

One ADI step with the shift ``p`` (``Re p < 0``) needs ``(Ã + p Ẽ)⁻¹``. Since
``Ã + pẼ = (1 + p) F − (1 − p) E = −(1 + p)(σE − F)`` with ``σ = (1 − p)/(1 + p)`` ::

    (Ã + p Ẽ)⁻¹ = −(σE − F)⁻¹ / (1 + p),

one call of :meth:`DiscreteSystem.shifted_solve` (one n×n sparse solve of method.md §2).
``Re p < 0`` maps to ``|σ| > 1``, away from the DC point ``σ = 1`` (``p = 0``); the shift
``p = λ̄_c`` maps to ``σ = 1/λ̄``, the mirror image of a discrete pole, as in IRKA. The dual
equation uses ``(Ãᵀ + pẼᵀ)⁻¹ = −(σE − F)⁻ᵀ / (1 + p)`` (``transpose=True``).

Shifts are *projection shifts*: the Ritz values of the pencil ``(Ã, Ẽ)`` projected onto an
orthonormal basis of a short block Krylov space of ``A`` (``Aᵀ`` for the dual) from ``B``
(``Cᵀ``), then, after each cycle, onto the columns that the last cycle added; the first cycle
starts with ``p = −1`` (``σ = ∞``: a solve with ``E``, i.e. with ``S``), the stiff end of the
spectrum. When there are
more candidates than ``max_shifts_per_cycle``, Penzl's min-max heuristic picks among them.
Complex shifts are used in conjugate pairs with the real double step of Benner, Kürschner and
Saak, so every factor is real. The iteration stops on the residual: the Lyapunov residual
after step ``i`` is ``W_i W_iᵀ``, and ``‖W_iᵀ W_i‖₂ / ‖B̃ᵀ B̃‖₂`` is also the relative
residual of the descriptor Stein equation, ``‖F P Fᵀ − E P Eᵀ + G Gᵀ‖₂ / ‖G Gᵀ‖₂``.

Square-root balancing (the HSVs are ``σ_i = sv_i(Rᵀ Z)``, ``Rᵀ Z = U Σ Xᵀ``) ::

    V = Z X_r Σ_r^{−1/2},     W = L U_r Σ_r^{−1/2}     (descriptor left basis, WᵀEV = I),

so the effective left basis of method.md §3 is ``W_r = Eᵀ W = R U_r Σ_r^{−1/2}`` and the
reduced model is in balanced coordinates. For the backward-Euler design model the a-priori
error bound is ``‖G − G_r‖_H∞ ≤ 2 Σ_{i>r} σ_i`` (discrete-time balanced truncation), and,
since ``‖·‖_H2 ≤ √min(m, p) ‖·‖_H∞`` for discrete-time systems,
``‖G − G_r‖_H2 ≤ 2 √min(m, p) Σ_{i>r} σ_i``. With low-rank Gramians the tail is summed over
the computed HSVs; the HSVs the factors miss are of the order of the ADI residual.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import ADI_RESIDUAL_TOL, ADI_MAX_STEPS
from ..errors import DesignImpossibleError, NumericalError, ParameterError

#: Block Krylov steps of ``A`` (from ``B``) whose span gives the initial projection shifts.
INITIAL_KRYLOV_BLOCKS: int = 8

#: Largest number of distinct shifts (a conjugate pair counts once) per ADI cycle; more
#: candidates are thinned by Penzl's heuristic. Kept at or below the shift-factor cache.
MAX_SHIFTS_PER_CYCLE: int = 12

#: Columns of a low-rank factor whose singular value is below this fraction of the largest
#: are dropped when the factor is compressed (float64 rounding of the products ``ZZᵀ``).
COMPRESSION_TOL: float = 1e-14

#: Compress the factor whenever it has grown by this many columns since the last compression
#: (bounds the memory of the factor at large n).
COMPRESS_EVERY_COLUMNS: int = 400

#: Ritz values with ``|Re p|`` below this are dropped as shifts (``p → 0`` is the DC point
#: ``σ = 1``, where the ADI step contributes nothing: its weight is ``√(−2 Re p)``).
MIN_SHIFT_REAL: float = 1e-12

#: A shift closer than this to ``p = −1`` (``σ = ∞``) is taken as ``p = −1`` exactly, whose
#: step is a solve with ``E`` alone: ``(Ã − Ẽ)⁻¹ = −E⁻¹/2``.
MINUS_ONE_TOL: float = 1e-10

#: The shift ``p = −1`` opens the first cycle: the backward-Euler spectrum (Cayley domain)
#: fills the disc of diameter [−1, 0], and the Krylov Ritz values of ``A`` only see its slow
#: end (near 0). A modest gain (default trunk: 32 instead of 37 steps for both Gramians).
STIFF_END_SHIFT: float = -1.0

#: A Ritz value with ``|Im p| ≤ REAL_SHIFT_RTOL |p|`` is used as a real shift.
REAL_SHIFT_RTOL: float = 1e-10

#: Hankel singular values below this fraction of the largest count as zero (rounding of the
#: square-root product ``RᵀZ``): the order cannot exceed their number.
HSV_ZERO_RTOL: float = 1e-13

#: Largest state dimension ``2n`` for which the dense Gramian path is allowed (test sizes).
DENSE_MAX_STATES: int = 2000

GRAMIAN_METHODS = ("adi", "dense")

Progress = Callable[[str, float], None] | None


# ---------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LowRankGramian:
    """A low-rank Gramian factor from LR-ADI (or from a dense solve, for small models).

    Attributes
    ----------
    factor : (2n, k) float
        ``Z`` with ``P ≈ Z Zᵀ`` (controllability), or ``L`` with ``Y ≈ L Lᵀ`` and
        ``Q = Eᵀ Y E`` (observability, descriptor form).
    residual_history : (steps,) float
        Relative residual ``‖WᵀW‖₂ / ‖B̃ᵀB̃‖₂`` after each ADI step.
    shifts : (steps,) complex
        The ADI shifts ``p`` (continuous, Cayley domain) in the order used; a conjugate
        pair appears once, with ``Im p > 0``.
    converged : bool
        The residual reached the tolerance.
    method : str
        ``"adi"`` or ``"dense"``.
    """

    factor: np.ndarray
    residual_history: np.ndarray
    shifts: np.ndarray
    converged: bool
    method: str

    @property
    def residual(self) -> float:
        """Final relative residual (0 for the dense path)."""
        return float(self.residual_history[-1]) if self.residual_history.size else 0.0


@dataclass(frozen=True)
class BalancedBases:
    """Bases of the balanced truncation of order ``r`` and what certifies them.

    Attributes
    ----------
    V : (2n, r) float
        Right basis ``V = Z X_r Σ_r^{−1/2}``.
    W : (2n, r) float
        Descriptor left basis ``W = L U_r Σ_r^{−1/2}`` with ``Wᵀ E V = I``.
    W_effective : (2n, r) float
        ``W_r = Eᵀ W`` (method.md §3), ``W_rᵀ V = I``.
    hsv : (k,) float
        Hankel singular values, decreasing (all those the factors resolve).
    error_bound_hinf : float
        ``2 Σ_{i>r} σ_i``: a-priori bound of ``‖G − G_r‖_H∞`` for the backward-Euler model.
    error_bound_h2 : float
        ``2 √min(m, p) Σ_{i>r} σ_i``: the implied bound of ``‖G − G_r‖_H2``.
    info : dict
        Gramian residuals, ranks, ADI steps, shifts.
    """

    V: np.ndarray
    W: np.ndarray
    W_effective: np.ndarray
    hsv: np.ndarray
    error_bound_hinf: float
    error_bound_h2: float
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# small dense helpers
# ---------------------------------------------------------------------------------------
def compress_factor(Z: np.ndarray, rtol: float = COMPRESSION_TOL) -> np.ndarray:
    """Column compression of a low-rank factor: ``Z̃`` with ``Z̃ Z̃ᵀ = Z Zᵀ`` to ``rtol``.

    Parameters
    ----------
    Z : (N, k) float
    rtol : float
        Singular values of ``Z`` below ``rtol · σ_max`` are dropped.

    Returns
    -------
    (N, k') float, ``k' ≤ k``, with orthogonal columns.
    """
    if Z.shape[1] == 0:
        return Z
    Q, Rf = np.linalg.qr(Z, mode="reduced")
    U, s, _ = np.linalg.svd(Rf)
    if s.size == 0 or s[0] == 0.0:
        return Z[:, :0]
    keep = int(np.sum(s > rtol * s[0]))
    return Q @ (U[:, :keep] * s[:keep])


def hankel_singular_values(Z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """HSVs ``σ_i = sv_i(Rᵀ Z)`` from ``P = Z Zᵀ`` and ``Q = R Rᵀ`` (decreasing)."""
    return np.linalg.svd(R.T @ Z, compute_uv=False)


def error_bounds(hsv: np.ndarray, order: int, n_inputs: int, n_outputs: int) -> tuple[float, float]:
    """A-priori error bounds of discrete balanced truncation at order ``r`` (method.md §3).

    Parameters
    ----------
    hsv : (k,) float
        Hankel singular values, decreasing.
    order : int
        ``r``.
    n_inputs, n_outputs : int
        ``m``, ``p``.

    Returns
    -------
    hinf_bound : float
        ``2 Σ_{i>r} σ_i`` bounds ``‖G − G_r‖_H∞``.
    h2_bound : float
        ``2 √min(m, p) Σ_{i>r} σ_i`` bounds ``‖G − G_r‖_H2`` (discrete time:
        ``‖·‖_H2² = (1/2π)∫‖G(e^{iθ})‖_F² dθ ≤ min(m, p) ‖·‖_H∞²``).
    """
    tail = float(np.sum(hsv[order:]))
    return 2.0 * tail, 2.0 * np.sqrt(min(n_inputs, n_outputs)) * tail


def square_root_bases(
    Z: np.ndarray, L: np.ndarray, R: np.ndarray, order: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Square-root balancing from low-rank factors.

    Parameters
    ----------
    Z : (2n, kz) float
        ``P ≈ Z Zᵀ``.
    L : (2n, kl) float
        ``Y ≈ L Lᵀ`` (descriptor observability Gramian).
    R : (2n, kl) float
        ``R = Eᵀ L``, so ``Q ≈ R Rᵀ``.
    order : int
        ``r``, at most the number of nonzero HSVs.

    Returns
    -------
    V, W, W_eff : (2n, r) float
        ``V = Z X_r Σ_r^{−1/2}``, ``W = L U_r Σ_r^{−1/2}``, ``W_eff = R U_r Σ_r^{−1/2}``;
        ``W_effᵀ V = I`` and the reduced Gramians are both ``diag(σ_1..σ_r)``.
    hsv : (min(kz, kl),) float
    """
    U, s, Xt = np.linalg.svd(R.T @ Z, full_matrices=False)
    n_nonzero = int(np.sum(s > HSV_ZERO_RTOL * s[0])) if s.size and s[0] > 0 else 0
    if order > n_nonzero:
        raise DesignImpossibleError(
            f"balanced truncation: order r = {order} exceeds the {n_nonzero} nonzero Hankel "
            f"singular values the Gramian factors resolve (the model is of lower order); "
            f"choose r ≤ {n_nonzero}"
        )
    scale = 1.0 / np.sqrt(s[:order])
    V = Z @ (Xt[:order].T * scale)
    W = L @ (U[:, :order] * scale)
    W_eff = R @ (U[:, :order] * scale)
    return V, W, W_eff, s


# ---------------------------------------------------------------------------------------
# shifts
# ---------------------------------------------------------------------------------------
def _orth(X: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the range of ``X`` (rank-revealing by SVD)."""
    if X.shape[1] == 0:
        return X
    U, s, _ = np.linalg.svd(X, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return X[:, :0]
    return U[:, s > 1e-12 * s[0]]


def _ritz_shifts(Q: np.ndarray, apply_At: Callable, apply_Et: Callable) -> np.ndarray:
    """Stable Ritz values of the pencil ``(Ã, Ẽ)`` on the orthonormal basis ``Q``.

    Eigenvalues with ``Re ≥ 0`` (possible for a Petrov projection) are mirrored into the
    left half-plane; the set returned is closed under conjugation.
    """
    if Q.shape[1] == 0:
        return np.zeros(0, dtype=complex)
    Ar = Q.T @ apply_At(Q)
    Er = Q.T @ apply_Et(Q)
    try:
        ev = sla.eigvals(Ar, Er)
    except (np.linalg.LinAlgError, ValueError):
        return np.zeros(0, dtype=complex)
    ev = ev[np.isfinite(ev)]
    ev = -np.abs(ev.real) + 1j * ev.imag
    ev = ev[np.abs(ev.real) > MIN_SHIFT_REAL]
    return ev


def _penzl_select(candidates: np.ndarray, count: int) -> np.ndarray:
    """Penzl's min-max heuristic: ``count`` shifts from a conjugation-closed candidate set.

    The first shift minimises ``max_t |(t − p)/(t + p̄)|`` over the candidates ``t``; each
    next one is the candidate where the ADI rational function of the shifts chosen so far
    is largest. Conjugate pairs are taken together.

    Returns
    -------
    (k,) complex
        One entry per real shift or conjugate pair (``Im p > 0``), ``k ≤ count``.
    """
    cand = candidates.copy()
    # one representative per real value / pair
    reps = []
    for c in cand:
        if abs(c.imag) <= REAL_SHIFT_RTOL * abs(c):
            reps.append(complex(c.real, 0.0))
        elif c.imag > 0:
            reps.append(complex(c))
    reps = np.array(reps, dtype=complex)
    if reps.size == 0:
        return reps
    full = np.concatenate([reps, np.conj(reps[reps.imag != 0])])

    def ratio(t: np.ndarray, p: complex) -> np.ndarray:
        return np.abs((t - p) / (t + np.conj(p)))

    def rational(t: np.ndarray, chosen: list[complex]) -> np.ndarray:
        val = np.ones(t.shape)
        for p in chosen:
            val *= ratio(t, p)
            if p.imag != 0:
                val *= ratio(t, np.conj(p))
        return val

    if reps.size <= count:
        return reps
    first = min(reps, key=lambda p: float(np.max(rational(full, [p]))))
    chosen = [first]
    while len(chosen) < count:
        vals = rational(reps, chosen)
        j = int(np.argmax(vals))
        if vals[j] == 0.0:
            break
        chosen.append(reps[j])
    return np.array(chosen, dtype=complex)


def _one_per_pair(shifts: np.ndarray) -> np.ndarray:
    """Real shifts as real, conjugate pairs once with ``Im > 0``; duplicates removed."""
    out: list[complex] = []
    for c in shifts:
        if abs(c.imag) <= REAL_SHIFT_RTOL * abs(c):
            c = complex(c.real, 0.0)
        elif c.imag < 0:
            continue
        if not any(abs(c - o) <= 1e-12 * abs(c) for o in out):
            out.append(complex(c))
    # real shifts first, then pairs, each by decreasing |p| (order is immaterial in exact
    # arithmetic; this one is deterministic)
    out.sort(key=lambda p: (p.imag != 0, -abs(p)))
    return np.array(out, dtype=complex)


# ---------------------------------------------------------------------------------------
# LR-ADI
# ---------------------------------------------------------------------------------------
def lr_adi(
    solve: Callable[[complex, np.ndarray], np.ndarray],
    apply_At: Callable[[np.ndarray], np.ndarray],
    apply_Et: Callable[[np.ndarray], np.ndarray],
    rhs: np.ndarray,
    initial_basis: np.ndarray,
    *,
    tol: float = ADI_RESIDUAL_TOL,
    max_steps: int = ADI_MAX_STEPS,
    max_shifts_per_cycle: int | None = None,
    initial_shifts: np.ndarray | None = None,
    progress: Progress = None,
    label: str = "LR-ADI",
) -> LowRankGramian:
    """Low-rank ADI for ``Ã X Ẽᵀ + Ẽ X Ãᵀ + B̃ B̃ᵀ = 0`` with projection shifts.

    Parameters
    ----------
    solve : callable(p, X) -> (Ã + pẼ)⁻¹ X
        ``X`` real (N, k); returns complex for complex ``p``.
    apply_At, apply_Et : callable(X) -> Ã X, Ẽ X
        Sparse products (used for the residual factor and the projection shifts).
    rhs : (N, k) float
        ``B̃``.
    initial_basis : (N, j) float
        Orthonormal basis whose Ritz values give the first shifts.
    tol : float
        Relative residual ``‖WᵀW‖₂/‖B̃ᵀB̃‖₂`` to stop at.
    max_steps : int
        Maximum number of solves.
    max_shifts_per_cycle : int or None
        Shifts per cycle (Penzl's heuristic thins larger candidate sets); default
        ``MAX_SHIFTS_PER_CYCLE``.
    initial_shifts : (j,) complex or None
        Shifts used before the Ritz values of ``initial_basis`` (one per conjugate pair).
    progress : callable(str, float) or None
    label : str
        Prefix of the progress messages.

    Returns
    -------
    LowRankGramian
        ``factor`` is ``Z`` with ``X ≈ Z Zᵀ``, compressed.

    Raises
    ------
    NumericalError
        When no usable shift can be found.

    Notes
    -----
    Real shift ``p``: ``V = (Ã + pẼ)⁻¹ W``, ``W ← W − 2p ẼV``, ``Z ← [Z, √(−2p) V]``.
    Complex pair ``(p, p̄)`` in one real double step: with ``γ = 2√(−Re p)``,
    ``β = Re p / Im p``, ``δ = Re V + β Im V``: ``W ← W + γ² Ẽδ``,
    ``Z ← [Z, γδ, γ√(β² + 1) Im V]``.
    """
    if max_shifts_per_cycle is None:
        max_shifts_per_cycle = MAX_SHIFTS_PER_CYCLE
    W = np.array(rhs, dtype=float, copy=True)
    b_norm = np.linalg.norm(W.T @ W, 2)
    if b_norm == 0.0:
        return LowRankGramian(np.zeros((W.shape[0], 0)), np.zeros(1), np.zeros(0, complex), True, "adi")
    blocks: list[np.ndarray] = []
    cycle_blocks: list[np.ndarray] = []
    history: list[float] = []
    used: list[complex] = []
    shifts = _one_per_pair(_penzl_select(_ritz_shifts(initial_basis, apply_At, apply_Et), max_shifts_per_cycle))
    if initial_shifts is not None:
        shifts = np.concatenate([np.asarray(initial_shifts, dtype=complex), shifts])
    last_shifts = shifts
    if shifts.size == 0:
        raise NumericalError(f"{label}: no stable Ritz value to use as an ADI shift")
    queue = list(shifts)
    n_cols_since = 0
    Z_compressed = np.zeros((W.shape[0], 0))
    log_tol = np.log(tol)
    res = 1.0
    steps = 0
    while steps < max_steps:
        if not queue:
            new = _ritz_shifts(_orth(np.hstack(cycle_blocks)) if cycle_blocks else initial_basis, apply_At, apply_Et)
            new = _one_per_pair(_penzl_select(new, max_shifts_per_cycle)) if new.size else new
            if new.size == 0:
                new = last_shifts  # reuse (their factors are cached)
            last_shifts = new
            queue = list(new)
            cycle_blocks = []
        p = complex(queue.pop(0))
        if abs(1.0 + p) < MINUS_ONE_TOL:
            p = complex(-1.0, 0.0)
        V = solve(p, W)
        steps += 1
        if p.imag == 0.0:
            pr = p.real
            V = np.real(V)
            W = W - 2.0 * pr * apply_Et(V)
            blk = np.sqrt(-2.0 * pr) * V
            new_blocks = [blk]
        else:
            gamma = 2.0 * np.sqrt(-p.real)
            beta = p.real / p.imag
            delta = V.real + beta * V.imag
            W = W + gamma**2 * apply_Et(delta)
            new_blocks = [gamma * delta, gamma * np.sqrt(beta**2 + 1.0) * V.imag]
        used.append(p)
        blocks.extend(new_blocks)
        cycle_blocks.extend(new_blocks)
        n_cols_since += sum(b.shape[1] for b in new_blocks)
        if n_cols_since >= COMPRESS_EVERY_COLUMNS:
            Z_compressed = compress_factor(np.hstack([Z_compressed] + blocks))
            blocks = []
            n_cols_since = 0
        res = float(np.linalg.norm(W.T @ W, 2) / b_norm)
        history.append(res)
        if progress is not None:
            frac = max(steps / max_steps, min(1.0, np.log(max(res, 1e-300)) / log_tol))
            progress(f"{label}: step {steps}, relative residual {res:.2e}", min(frac, 1.0))
        if res <= tol:
            break
    Z = compress_factor(np.hstack([Z_compressed] + blocks))
    return LowRankGramian(Z, np.array(history), np.array(used, dtype=complex), res <= tol, "adi")


def _block_krylov(apply_op: Callable, start: np.ndarray, blocks: int) -> np.ndarray:
    """Orthonormal basis of ``[X, op X, …, op^{blocks−1} X]`` (block Gram–Schmidt, twice)."""
    Q = _orth(start)
    basis = [Q]
    for _ in range(blocks - 1):
        X = apply_op(basis[-1])
        for _ in range(2):
            for Qj in basis:
                X = X - Qj @ (Qj.T @ X)
        Qn = _orth(X)
        if Qn.shape[1] == 0:
            break
        basis.append(Qn)
    return np.hstack(basis)


# ---------------------------------------------------------------------------------------
# Gramians of the descriptor model
# ---------------------------------------------------------------------------------------
def _output(system, output) -> sp.csr_matrix:
    if isinstance(output, str):
        return system.model.output_matrix(output)
    C = sp.csr_matrix(output)
    if C.shape[1] != system.nx:
        raise ParameterError("output", f"the output matrix has {C.shape[1]} columns, the state has {system.nx} "
                                       "(balanced truncation)")
    return C


def _cayley_solver(system, transpose: bool) -> Callable[[complex, np.ndarray], np.ndarray]:
    """``(Ã + pẼ)⁻¹ X = −(σE − F)⁻¹ X / (1 + p)``, ``σ = (1 − p)/(1 + p)`` (module docstring).

    With ``transpose`` the same for ``(Ãᵀ + pẼᵀ)``. At ``p = −1`` (``σ = ∞``) the step is
    ``−E⁻¹X/2`` (``−E⁻ᵀX/2``): ``E⁻¹x = (S⁻¹x_v, x_q + hS⁻¹x_v)``,
    ``E⁻ᵀy = (S⁻¹(y_v + hy_q), y_q)``, one solve with the cached factor of ``S``.
    """
    n, h = system.n, system.model.h

    def solve(p: complex, X: np.ndarray) -> np.ndarray:
        if p == -1.0:
            if not transpose:
                v = system.solve_S(X[:n])
                return -0.5 * np.vstack([v, X[n:] + h * v])
            return -0.5 * np.vstack([system.solve_S(X[:n] + h * X[n:]), X[n:]])
        sigma = (1.0 - p) / (1.0 + p)
        out = system.shifted_solve(sigma if p.imag else sigma.real, X, transpose=transpose)
        return out * (-1.0 / (1.0 + p)) if p.imag else out * (-1.0 / (1.0 + p.real))

    return solve


def controllability_gramian(
    system,
    *,
    tol: float = ADI_RESIDUAL_TOL,
    max_steps: int = ADI_MAX_STEPS,
    progress: Progress = None,
) -> LowRankGramian:
    """Low-rank factor ``Z``, ``P ≈ ZZᵀ``, of ``A P Aᵀ − P + BBᵀ = 0`` (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
        The factorised backward-Euler descriptor model (method.md §2).
    tol : float
        Relative Stein residual ``‖FPFᵀ − EPEᵀ + GGᵀ‖₂/‖GGᵀ‖₂`` to reach.
    max_steps : int
        Maximum ADI steps (one sparse shifted factorisation each).
    progress : callable(str, float) or None

    Returns
    -------
    LowRankGramian
        ``factor`` is ``Z`` (2n, k); ``ZZᵀ`` has the units of ``x xᵀ`` per N² of input.
    """
    E, F = system.model.E(), system.model.F()
    G = system.model.G().toarray()
    S = E + F
    D = F - E

    solve = _cayley_solver(system, transpose=False)

    basis = _block_krylov(system.apply_A, G, INITIAL_KRYLOV_BLOCKS)
    return lr_adi(
        solve, lambda X: D @ X, lambda X: S @ X, np.sqrt(2.0) * G, basis,
        initial_shifts=np.array([STIFF_END_SHIFT]), tol=tol, max_steps=max_steps, progress=progress, label="BT controllability Gramian",
    )


def observability_gramian(
    system,
    output: str | np.ndarray | sp.spmatrix = "all",
    *,
    tol: float = ADI_RESIDUAL_TOL,
    max_steps: int = ADI_MAX_STEPS,
    progress: Progress = None,
) -> LowRankGramian:
    """Low-rank factor ``L``, ``Y ≈ LLᵀ``, of ``FᵀYF − EᵀYE + CᵀC = 0``; ``Q = EᵀYE``.

    ``Q`` solves ``AᵀQA − Q + CᵀC = 0`` (method.md §3). The dual ADI works on the triple
    ``(Ãᵀ, Ẽᵀ, √2 Cᵀ)`` with transposed shifted solves.

    Parameters
    ----------
    system : DiscreteSystem
    output : {"measured", "tracked", "all"} or (p, 2n) matrix
        Outputs ``y = C x`` the Gramian weighs (default: measured and tracked rows).
    tol, max_steps, progress
        As :func:`controllability_gramian`.

    Returns
    -------
    LowRankGramian
        ``factor`` is ``L`` (2n, k).
    """
    E, F = system.model.E(), system.model.F()
    C = _output(system, output)
    Ct = C.T.toarray()
    St = (E + F).T.tocsr()
    Dt = (F - E).T.tocsr()

    solve = _cayley_solver(system, transpose=True)

    basis = _block_krylov(system.apply_AT, Ct, INITIAL_KRYLOV_BLOCKS)
    return lr_adi(
        solve, lambda X: Dt @ X, lambda X: St @ X, np.sqrt(2.0) * Ct, basis,
        initial_shifts=np.array([STIFF_END_SHIFT]), tol=tol, max_steps=max_steps, progress=progress, label="BT observability Gramian",
    )


def dense_gramian_factors(system, output="all") -> tuple[LowRankGramian, LowRankGramian]:
    """Exact Gramian factors by dense Stein solves (``2n ≤ DENSE_MAX_STATES`` only).

    Returns
    -------
    controllability, observability : LowRankGramian
        ``Z`` with ``P = ZZᵀ``, and ``L`` with ``Y = LLᵀ`` (``Q = EᵀYE``).
    """
    nx = system.nx
    if nx > DENSE_MAX_STATES:
        raise ParameterError(
            "gramians", f"'dense' is for 2n ≤ {DENSE_MAX_STATES} states, the model has {nx}; use 'adi' "
            "(balanced truncation)"
        )
    A, B = system.model.dense_state_space()
    C = _output(system, output).toarray()
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    Q = sla.solve_discrete_lyapunov(A.T, C.T @ C)

    def psd_factor(X: np.ndarray) -> np.ndarray:
        w, U = np.linalg.eigh(0.5 * (X + X.T))
        keep = w > COMPRESSION_TOL**2 * max(w.max(), 0.0) * 10 if w.max() > 0 else np.zeros_like(w, bool)
        return U[:, keep] * np.sqrt(w[keep])

    Z = psd_factor(P)
    R = psd_factor(Q)
    L = np.linalg.solve(system.model.E().toarray().T, R)
    one = np.zeros(1)
    empty = np.zeros(0, complex)
    return (LowRankGramian(Z, one, empty, True, "dense"), LowRankGramian(L, one, empty, True, "dense"))


# ---------------------------------------------------------------------------------------
# balanced truncation
# ---------------------------------------------------------------------------------------
def gramian_factors(
    system,
    *,
    output: str | np.ndarray | sp.spmatrix = "all",
    gramians: str = "adi",
    tol: float = ADI_RESIDUAL_TOL,
    max_steps: int = ADI_MAX_STEPS,
    progress: Progress = None,
) -> tuple[LowRankGramian, LowRankGramian]:
    """Both Gramian factors of the backward-Euler model (method.md §3), checked.

    Parameters
    ----------
    system : DiscreteSystem
        The factorised descriptor model ``E x⁺ = F x + G u`` (method.md §2).
    output : {"measured", "tracked", "all"} or (p, 2n) matrix
        The outputs ``C`` of the observability Gramian (default: all, as the other reducers).
    gramians : {"adi", "dense"}
        Low-rank ADI (any size) or dense Stein solves (``2n ≤ DENSE_MAX_STATES``).
    tol : float
        ADI relative residual tolerance.
    max_steps : int
        ADI step limit per Gramian.
    progress : callable(str, float) or None

    Returns
    -------
    controllability, observability : LowRankGramian
        ``Z`` (``P ≈ ZZᵀ``) and ``L`` (``Y ≈ LLᵀ``, ``Q = EᵀYE``).

    Raises
    ------
    ParameterError
        Unknown Gramian method, or a bad output matrix.
    NumericalError
        An ADI iteration did not reach its tolerance.
    """
    if gramians not in GRAMIAN_METHODS:
        raise ParameterError("gramians", f"must be one of {GRAMIAN_METHODS}, got {gramians!r} (balanced truncation)")
    C = _output(system, output)
    if gramians == "dense":
        return dense_gramian_factors(system, C)
    sub = None if progress is None else (lambda msg, f: progress(msg, 0.5 * f))
    gc = controllability_gramian(system, tol=tol, max_steps=max_steps, progress=sub)
    sub = None if progress is None else (lambda msg, f: progress(msg, 0.5 + 0.5 * f))
    go = observability_gramian(system, C, tol=tol, max_steps=max_steps, progress=sub)
    for name, g in (("controllability", gc), ("observability", go)):
        if not g.converged:
            raise NumericalError(
                f"balanced truncation: the {name} Gramian's LR-ADI stopped after "
                f"{g.residual_history.size} steps at relative residual {g.residual:.2e} "
                f"(tolerance {tol:.1e}); raise max_steps or loosen the tolerance"
            )
    return gc, go


def balanced_bases(
    system,
    order: int,
    *,
    output: str | np.ndarray | sp.spmatrix = "all",
    gramians: str = "adi",
    tol: float = ADI_RESIDUAL_TOL,
    max_steps: int = ADI_MAX_STEPS,
    factors: tuple[LowRankGramian, LowRankGramian] | None = None,
    progress: Progress = None,
) -> BalancedBases:
    """Square-root balanced truncation bases of the backward-Euler model (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
        The factorised descriptor model ``E x⁺ = F x + G u`` (method.md §2).
    order : int
        Reduced order ``r ≥ 1``.
    output, gramians, tol, max_steps, progress
        As :func:`gramian_factors` (ignored but ``output`` when ``factors`` is given).
    factors : (LowRankGramian, LowRankGramian) or None
        Gramian factors from :func:`gramian_factors` for the same ``output``, to reduce at
        several orders without solving again.

    Returns
    -------
    BalancedBases

    Raises
    ------
    ParameterError
        Bad order or Gramian method.
    DesignImpossibleError
        ``r`` exceeds the number of nonzero HSVs.
    NumericalError
        An ADI iteration did not reach its tolerance.
    """
    if not isinstance(order, (int, np.integer)) or isinstance(order, bool) or order < 1:
        raise ParameterError("order", f"must be a positive integer, got {order!r} (balanced truncation)")
    C = _output(system, output)
    if factors is None:
        factors = gramian_factors(system, output=C, gramians=gramians, tol=tol, max_steps=max_steps, progress=progress)
    gc, go = factors
    Z, L = gc.factor, go.factor
    R = np.asarray(system.model.E().T @ L)
    V, W, W_eff, hsv = square_root_bases(Z, L, R, int(order))
    hinf, h2 = error_bounds(hsv, int(order), system.m, C.shape[0])
    info = {
        "gramians": gc.method,
        "controllability_rank": int(Z.shape[1]),
        "observability_rank": int(L.shape[1]),
        "controllability_residual": gc.residual,
        "observability_residual": go.residual,
        "adi_steps": [int(gc.residual_history.size if gc.method == "adi" else 0),
                      int(go.residual_history.size if go.method == "adi" else 0)],
        "controllability_shifts": gc.shifts.tolist(),
        "observability_shifts": go.shifts.tolist(),
        "hsv": hsv.tolist(),
        "error_bound_hinf": hinf,
        "error_bound_h2": h2,
        "error_bound_note": (
            "2·sum of the tail HSVs bounds the H-infinity error of the backward-Euler reduced "
            "model against the backward-Euler full model (the H2 bound has the extra factor "
            "sqrt(min(m, p))); tail summed over the HSVs the Gramian factors resolve"
        ),
        "n_outputs": int(C.shape[0]),
    }
    return BalancedBases(V, W, W_eff, hsv, hinf, h2, info)


def balanced_truncation(
    system,
    order: int,
    *,
    output: str | np.ndarray | sp.spmatrix = "all",
    gramians: str = "adi",
    design: str = "zoh",
    coordinates: str = "balanced",
    tol: float = ADI_RESIDUAL_TOL,
    max_steps: int = ADI_MAX_STEPS,
    factors: tuple[LowRankGramian, LowRankGramian] | None = None,
    progress: Progress = None,
):
    """Balanced truncation of order ``r`` as a :class:`ReducedModel` (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
    order : int
        ``r``.
    output, gramians, tol, max_steps, factors, progress
        As :func:`balanced_bases`.
    design : {"zoh", "backward-euler"}
        Passed to ``make_reduced_model`` (method.md §8). The a-priori bound in ``info``
        is that of the ``"backward-euler"`` design model.
    coordinates : {"balanced", "as-is"}
        Passed to ``make_reduced_model``: ``"balanced"`` balances the final design model
        (for ``"zoh"`` the square-root bases alone do not); ``"as-is"`` keeps the
        square-root coordinates (``W_rᵀ P W_r = Vᵀ Q V = diag(σ_1..σ_r)``).

    Returns
    -------
    ReducedModel
        ``method="bt"``; ``info`` carries the HSVs, the bounds and the ADI record.
    """
    from .projection import make_reduced_model

    bases = balanced_bases(
        system, order, output=output, gramians=gramians, tol=tol, max_steps=max_steps,
        factors=factors, progress=progress,
    )
    return make_reduced_model(
        system, bases.V, bases.W, "bt", design=design, coordinates=coordinates, info=dict(bases.info)
    )


def bt_reducer(
    system,
    *,
    output: str | np.ndarray | sp.spmatrix = "all",
    gramians: str = "adi",
    design: str = "zoh",
    coordinates: str = "balanced",
    tol: float = ADI_RESIDUAL_TOL,
    max_steps: int = ADI_MAX_STEPS,
    progress: Progress = None,
) -> Callable[[int], object]:
    """A callable ``r ↦ ReducedModel`` that solves for the Gramians once (on first call).

    For order scans (a table of H2 errors, the order criterion): each further order costs
    one small SVD and one projection. Parameters as :func:`balanced_truncation`.
    """
    cache: dict[str, tuple[LowRankGramian, LowRankGramian]] = {}

    def reduce(order: int):
        if "f" not in cache:
            cache["f"] = gramian_factors(
                system, output=output, gramians=gramians, tol=tol, max_steps=max_steps, progress=progress
            )
        return balanced_truncation(
            system, order, output=output, design=design, coordinates=coordinates, factors=cache["f"]
        )

    return reduce
