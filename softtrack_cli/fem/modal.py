"""Lowest natural frequencies and Rayleigh damping ratios (method.md §2, §3 modal truncation).

Solves ``K φ = ω² M φ`` for the eigenvalues nearest a shift ``σ`` (in ω², rad²/s²) by
shift-invert Lanczos (``scipy.sparse.linalg.eigsh``), with the operator
``(K − σ M)⁻¹`` applied through one sparse factorisation from
:func:`softtrack_cli.linsolve.factorize` (CHOLMOD when available: ``K − σM`` is SPD
for ``σ`` below the lowest eigenvalue, which includes ``σ = 0`` once the body is clamped).
The damping ratio of mode ``k`` under ``D = a_M M + a_K K`` is
``ζ_k = a_M / (2 ω_k) + a_K ω_k / 2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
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

    Parameters
    ----------
    K : (n, n) sparse, N/m
        Symmetric; positive definite for a clamped body.
    M : (n, n) sparse, kg
        Symmetric positive definite.
    n_modes : int
        Number of modes (1 <= n_modes < n).
    rayleigh_mass : float, 1/s
        ``a_M``, for the damping ratios.
    rayleigh_stiffness : float, s
        ``a_K``.
    shift : float, rad²/s²
        ``σ`` of the shift-invert. Keep it below the lowest eigenvalue so that ``K − σM``
        is positive definite (use a small negative value for an unconstrained body).
    return_modes : bool
        Also return the mode shapes.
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
    K = sp.csr_matrix(K)
    M = sp.csr_matrix(M)
    n = K.shape[0]
    if K.shape != (n, n) or M.shape != (n, n):
        raise ValueError(f"K {K.shape} and M {M.shape} must be square of the same size")
    if not 1 <= n_modes < n:
        raise ValueError(f"n_modes must be in [1, {n - 1}], got {n_modes}")
    if progress is not None:
        progress("factorising K - shift M", 0.0)
    shifted = (K - shift * M).tocsc()
    try:
        factor = factorize(shifted, spd=True, backend=backend)
    except NumericalError:
        if backend != "auto":
            raise
        factor = factorize(shifted, spd=False, backend="splu")  # σ above the lowest ω²
    if progress is not None:
        progress("Lanczos iteration", 0.3)
    op_inv = spla.LinearOperator((n, n), matvec=factor.solve, matmat=factor.solve, dtype=float)
    try:
        # a fixed start vector makes the result, and every artifact built on it, reproducible
        start = np.random.default_rng(0).standard_normal(n)
        vals, vecs = spla.eigsh(
            K, k=n_modes, M=M, sigma=shift, which="LM", OPinv=op_inv, tol=EIGSH_TOL, v0=start
        )
    except spla.ArpackNoConvergence as exc:
        raise NumericalError(f"modal analysis: Lanczos did not converge for {n_modes} modes: {exc}") from exc
    order = np.argsort(vals)
    vals = vals[order]
    vecs = vecs[:, order]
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
