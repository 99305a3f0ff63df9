"""The modes of ``K φ = ω² M φ``, natural frequencies, Rayleigh damping ratios (method.md §2, §3).

:func:`lowest_modes` is the project's one modal eigensolver: the ``k`` eigenpairs nearest a
shift ``σ`` (in ω², rad²/s²) by shift-invert Lanczos (``scipy.sparse.linalg.eigsh``), with the
operator ``(K − σ M)⁻¹`` applied through one sparse factorisation from
:func:`softtrack_cli.linsolve.factorize` (CHOLMOD when available: ``K − σM`` is SPD
for ``σ`` below the lowest eigenvalue, which includes ``σ = 0`` once the body is clamped), and
the modes M-orthonormalised (``ΦᵀMΦ = I``, ``ΦᵀKΦ = diag(ω²)``). Modal truncation, IRKA's
modal start, the order criterion and the discretisation gap (reduction/) call it;
:func:`natural_frequencies` turns its eigenvalues into frequencies and damping ratios.
The damping ratio of mode ``k`` under ``D = a_M M + a_K K`` is
``ζ_k = a_M / (2 ω_k) + a_K ω_k / 2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import NumericalError
from ..linsolve import factorize
from .mass import rayleigh_damping_ratio

Progress = Callable[[str, float], None]

#: Relative tolerance of the Lanczos iteration on the eigenvalues: far below the
#: discretisation error of any mesh (~1e-3), so the frequencies are exact for the model.
EIGSH_TOL = 1e-10

#: Eigenvalues ω² below this fraction of the largest one found are rigid-body (zero) modes
#: of an unconstrained body, reported with frequency 0.
ZERO_MODE_REL = 1e-9

#: Every mode (``k ≥ n − 1``, which ARPACK cannot return) is computed densely, and only up to
#: this size: beyond it, asking for every mode of ``K φ = ω² M φ`` is a mistake of the caller.
DENSE_ALL_MODES_MAX_N = 4000


@dataclass(frozen=True)
class ModalResult:
    """Lowest modes of ``K φ = ω² M φ``.

    Attributes
    ----------
    frequencies_hz : (k,) float, Hz
        Ascending ``ω / 2π``.
    damping_ratios : (k,) float
        Rayleigh ``ζ`` of each mode (NaN for a zero mode).
    modes : (n, k) float or None
        M-orthonormal mode shapes (``ΦᵀMΦ = I``) when asked for.
    eigenvalues : (k,) float, rad²/s²
        ``ω²``.
    """

    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    modes: np.ndarray | None
    eigenvalues: np.ndarray


def lowest_modes(
    K: sp.spmatrix,
    M: sp.spmatrix,
    k: int,
    *,
    shift: float = 0.0,
    tol: float = EIGSH_TOL,
    backend: str = "auto",
    seed: int = 0,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` eigenpairs of ``K φ = ω² M φ`` nearest ``shift`` (the lowest, by default).

    Shift-invert Lanczos on ``(K − σM)⁻¹ M`` with ``K − σM`` factorised once
    (:func:`~softtrack_cli.linsolve.factorize`: Cholesky, or LU when ``σ`` lies above
    the lowest eigenvalue and the backend is ``"auto"``), from a fixed start vector so that
    the modes, and every artifact built on them, are reproducible. The eigenvectors are then
    M-orthonormalised by the Cholesky factor of ``ΦᵀMΦ`` (ARPACK's are so to its tolerance
    only). Every mode (``k ≥ n − 1``) is computed densely (``n ≤``
    :data:`DENSE_ALL_MODES_MAX_N`).

    Parameters
    ----------
    K : (n, n) sparse, N/m
        Symmetric; positive definite for a clamped body.
    M : (n, n) sparse, kg
        Symmetric positive definite.
    k : int
        Number of modes, ``1 ≤ k ≤ n``.
    shift : float, rad²/s²
        ``σ`` of the shift-invert. Keep it below the lowest eigenvalue so that ``K − σM``
        is positive definite (a small negative value for an unconstrained body).
    tol : float
        Relative tolerance of the Lanczos iteration on the eigenvalues.
    backend : {"auto", "cholmod", "cvxopt", "splu"}
        Factorisation of ``K − σ M``.
    seed : int
        Seed of the start vector.
    progress : callable(str, float), optional

    Returns
    -------
    omega_sq : (k,) float, rad²/s²
        ``ω²``, ascending.
    Phi : (n, k) float
        The modes, ``ΦᵀMΦ = I`` and ``ΦᵀKΦ = diag(ω²)``.

    Raises
    ------
    ValueError
        For inconsistent shapes or ``k``.
    NumericalError
        If ``K − σM`` cannot be factorised or the Lanczos iteration does not converge.
    """
    K = sp.csr_matrix(K)
    M = sp.csr_matrix(M)
    n = K.shape[0]
    if K.shape != (n, n) or M.shape != (n, n):
        raise ValueError(f"K {K.shape} and M {M.shape} must be square of the same size")
    if not 1 <= k <= n:
        raise ValueError(f"the number of modes must be in [1, {n}], got {k}")
    if k >= n - 1:
        if n > DENSE_ALL_MODES_MAX_N:
            raise ValueError(f"every mode ({k} of n = {n}) asked of K φ = ω² M φ: at most "
                             f"{n - 2} can be computed for n > {DENSE_ALL_MODES_MAX_N}")
        vals, vecs = sla.eigh(K.toarray(), M.toarray())
        keep = np.sort(np.argsort(np.abs(vals - shift), kind="stable")[:k])
        return vals[keep], vecs[:, keep]
    if progress is not None:
        progress("factorising K - shift M", 0.0)
    shifted = (K - shift * M).tocsc()
    try:
        try:
            factor = factorize(shifted, spd=True, backend=backend)
        except NumericalError:
            if backend != "auto":
                raise
            factor = factorize(shifted, spd=False, backend="splu")  # σ above the lowest ω²
    except NumericalError as exc:
        raise NumericalError(f"modal analysis: K − {shift:g}·M could not be factorised (is K "
                             f"singular? use a negative shift): {exc}") from exc
    if progress is not None:
        progress("Lanczos iteration", 0.3)
    op_inv = spla.LinearOperator((n, n), matvec=factor.solve, matmat=factor.solve, dtype=float)
    start = np.random.default_rng(seed).standard_normal(n)
    try:
        vals, vecs = spla.eigsh(K, k=k, M=M, sigma=shift, which="LM", OPinv=op_inv, tol=tol,
                                v0=start)
    except spla.ArpackError as exc:  # includes ArpackNoConvergence
        raise NumericalError(f"modal analysis: Lanczos did not converge for {k} modes: "
                             f"{exc}") from exc
    order = np.argsort(vals)
    vals, vecs = vals[order], vecs[:, order]
    G = vecs.T @ (M @ vecs)
    Lc = np.linalg.cholesky(0.5 * (G + G.T))
    vecs = sla.solve_triangular(Lc, vecs.T, lower=True).T
    return vals, vecs


def natural_frequencies(
    K: sp.spmatrix,
    M: sp.spmatrix,
    n_modes: int = 6,
    *,
    rayleigh_mass: float = 0.0,
    rayleigh_stiffness: float = 0.0,
    shift: float = 0.0,
    return_modes: bool = False,
    backend: str = "auto",
    progress: Progress | None = None,
) -> ModalResult:
    """The ``n_modes`` natural frequencies nearest ``shift`` (the lowest, by default).

    The modes are those of :func:`lowest_modes`; a mode whose ``ω²`` is below
    :data:`ZERO_MODE_REL` of the largest one found is a rigid-body mode, frequency 0.

    Parameters
    ----------
    K : (n, n) sparse, N/m
        Symmetric; positive definite for a clamped body.
    M : (n, n) sparse, kg
        Symmetric positive definite.
    n_modes : int
        Number of modes (``1 ≤ n_modes ≤ n``).
    rayleigh_mass : float, 1/s
        ``a_M``, for the damping ratios.
    rayleigh_stiffness : float, s
        ``a_K``.
    shift : float, rad²/s²
        ``σ`` of the shift-invert. Keep it below the lowest eigenvalue so that ``K − σM``
        is positive definite (use a small negative value for an unconstrained body).
    return_modes : bool
        Also return the mode shapes (M-orthonormal).
    backend : {"auto", "cholmod", "cvxopt", "splu"}
        Factorisation of ``K − σ M``.
    progress : callable, optional

    Returns
    -------
    ModalResult

    Raises
    ------
    ValueError
        For inconsistent shapes or ``n_modes``.
    NumericalError
        If ``K − σM`` cannot be factorised or the Lanczos iteration does not converge.
    """
    vals, vecs = lowest_modes(K, M, n_modes, shift=shift, backend=backend, progress=progress)
    scale = max(abs(vals).max(), np.finfo(float).tiny)
    zero = abs(vals) <= ZERO_MODE_REL * scale
    omega = np.sqrt(np.clip(vals, 0.0, None))
    freqs = omega / (2 * np.pi)
    freqs[zero] = 0.0
    zeta = np.full(n_modes, np.nan)
    pos = freqs > 0
    zeta[pos] = rayleigh_damping_ratio(freqs[pos], rayleigh_mass, rayleigh_stiffness)
    if progress is not None:
        progress("modal analysis done", 1.0)
    return ModalResult(freqs, zeta, vecs if return_modes else None, vals)


def rayleigh_for_modes(
    K: sp.spmatrix,
    M: sp.spmatrix,
    damping_ratio: float,
    modes: tuple[int, int] = (1, 3),
    *,
    backend: str = "auto",
    progress: Progress | None = None,
) -> tuple[float, float, ModalResult]:
    """Rayleigh coefficients giving ``ζ`` at two of the body's own modes.

    Parameters
    ----------
    K : (n, n) sparse, N/m
    M : (n, n) sparse, kg
    damping_ratio : float
        ``ζ`` (e.g. 0.07).
    modes : (int, int)
        1-based mode numbers (ascending frequency). The default ``(1, 3)`` picks the first
        and second bending modes of a body whose bending modes come in pairs (a trunk or a
        square beam: modes 1-2 and 3-4).
    backend : str
        Factorisation backend for the modal analysis.
    progress : callable, optional

    Returns
    -------
    a_M : float, 1/s
    a_K : float, s
    modal : ModalResult
        The modes up to ``max(modes)``, with their damping ratios under ``(a_M, a_K)``.
    """
    from .mass import rayleigh_coefficients

    i, j = modes
    if not (1 <= i and 1 <= j and i != j):
        raise ValueError(f"modes must be two distinct 1-based mode numbers, got {modes}")
    res = natural_frequencies(K, M, max(i, j), backend=backend, progress=progress)
    a_m, a_k = rayleigh_coefficients(damping_ratio, res.frequencies_hz[i - 1], res.frequencies_hz[j - 1])
    zeta = rayleigh_damping_ratio(res.frequencies_hz, a_m, a_k)
    return a_m, a_k, ModalResult(res.frequencies_hz, zeta, None, res.eigenvalues)
