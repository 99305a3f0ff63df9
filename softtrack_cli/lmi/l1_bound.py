"""The ℓ1 impulse-response bound beside (35) (method.md §7).

For a start at rest, ``‖ε_k‖ ≤ η`` and ``‖s*_k‖ ≤ s̄``,
``sup_k ‖x_r,k‖ ≤ η Σ_j ‖C_x G^j Ẽ‖ + s̄ Σ_j ‖C_x G^j B̃‖`` (truncated with a rigorous tail
bound). (35) covers any start (the loop converges to the manifold (36) and stays in it); the
ℓ1 bound covers a start at rest only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import NumericalError
from .closed_loop import ClosedLoop, spectral_radius
from .stein import stein_solve

#: The ℓ1 sum stops when the rigorous tail bound is below this fraction of the partial sum.
L1_TAIL_RTOL = 1e-6
#: Hard limit of terms of the ℓ1 sum (ρ(G) = 0.999 needs about 1.4e4 terms for 1e-6).
L1_MAX_TERMS = 200_000
#: The contraction norm of the tail bound is built for ρ̄ = ρ(G) + this × (1 − ρ(G)).
L1_CONTRACTION_GAP = 0.5
#: Relative inflation of the floating-point ℓ1 sums to cover their own rounding
#: (≤ terms × u ≈ 2e-11 for 2e5 terms).
L1_ROUNDING_INFLATION = 1e-10


@dataclass(frozen=True)
class L1Bound:
    """``sup_k ‖x_r,k‖ ≤ η Σ_j ‖C_x G^j Ẽ‖₂ + s̄ Σ_j ‖C_x G^j B̃‖₂`` for a start at rest.

    Covers: ``ξ_0 = 0`` (plant, observer error, reference and integrator at rest), every
    ``‖ε_k‖ ≤ η`` and ``‖s*_k‖ ≤ s̄``, every ``k``. It does not cover other starts.

    Attributes
    ----------
    sup_x_r : float
        Bound of ``sup_k ‖x_r,k‖`` (units of the reduced state).
    radius_sq : float
        ``sup_x_r²``, comparable with (41) and with ``c``.
    sup_xi : float
        Bound of ``sup_k ‖ξ_k‖`` (``η Σ‖G^j Ẽ‖ + s̄ Σ‖G^j B̃‖``).
    sum_eps, sum_ref : float
        ``Σ_j ‖C_x G^j Ẽ‖₂`` and ``Σ_j ‖C_x G^j B̃‖₂`` (tails included).
    terms : int
        Terms summed explicitly.
    tail_bound : float
        Bound of the neglected tail of ``sum_eps + sum_ref``.
    contraction : float
        ``‖G‖`` in the norm used for the tail (< 1).
    """

    sup_x_r: float
    radius_sq: float
    sup_xi: float
    sum_eps: float
    sum_ref: float
    terms: int
    tail_bound: float
    contraction: float


def l1_bound(loop: ClosedLoop, C_x: np.ndarray, eta: float, s_bar: float, *,
             rtol: float = L1_TAIL_RTOL, max_terms: int = L1_MAX_TERMS) -> L1Bound:
    """The ℓ1 impulse-response bound beside (35) (method.md §7).

    The tail ``Σ_{j ≥ J}`` is bounded in the norm ``‖v‖_Π = √(vᵀΠv)``, ``Π`` the solution of
    ``GᵀΠG = ρ̄²(Π − I)`` with ``ρ̄ ∈ (ρ(G), 1)``, in which ``G`` contracts by
    ``c = ‖Lᵀ G L⁻ᵀ‖₂ < 1`` (``Π = LLᵀ``, computed): for each column block ``Y``,
    ``Σ_{j≥J} ‖C G^j Y‖₂ ≤ ‖C L⁻ᵀ‖₂ ‖Lᵀ G^J Y‖₂ / (1 − c)``.

    Parameters
    ----------
    loop : ClosedLoop
    C_x : (r, n_ξ) float
        Rows of the quantity bounded (``x_r``).
    eta, s_bar : float, ≥ 0
    rtol : float
        Stop when the tail bound is below ``rtol`` times the partial sums.
    max_terms : int

    Returns
    -------
    L1Bound

    Raises
    ------
    NumericalError
        ``ρ(G) ≥ 1`` (no finite bound) or the sum did not reach ``rtol`` in ``max_terms``.
    """
    G, Bt, Et = loop.G, loop.B_tilde, loop.E_tilde
    rho = spectral_radius(G)
    if not rho < 1.0:
        raise NumericalError(f"ℓ1 bound: the loop is not stable (ρ(G) = {rho:.6f} ≥ 1)")
    rb = rho + L1_CONTRACTION_GAP * (1.0 - rho)
    Pi = stein_solve(G.T / rb, np.eye(G.shape[0]))
    Lc = np.linalg.cholesky(Pi)
    Linv_T = sla.solve_triangular(Lc, np.eye(G.shape[0]), lower=True).T     # L⁻ᵀ
    c = float(np.linalg.norm(Lc.T @ G @ Linv_T, 2))
    if not c < 1.0:
        raise NumericalError(f"ℓ1 bound: no contraction norm found (c = {c:.6f})")
    CL = float(np.linalg.norm(C_x @ Linv_T, 2))
    CLxi = float(np.linalg.norm(Linv_T, 2))
    ms = Bt.shape[1]
    Y = np.hstack([Bt, Et])
    se = sr = xe = xr = 0.0
    tail = np.inf
    j = 0
    while j < max_terms:
        CY = C_x @ Y
        sr += float(np.linalg.norm(CY[:, :ms], 2)) if ms else 0.0
        se += float(np.linalg.norm(CY[:, ms:], 2)) if Et.shape[1] else 0.0
        xr += float(np.linalg.norm(Y[:, :ms], 2)) if ms else 0.0
        xe += float(np.linalg.norm(Y[:, ms:], 2)) if Et.shape[1] else 0.0
        Y = G @ Y
        j += 1
        if j % 16 == 0 or j == 1:
            LY = Lc.T @ Y
            t_r = float(np.linalg.norm(LY[:, :ms], 2)) / (1.0 - c) if ms else 0.0
            t_e = float(np.linalg.norm(LY[:, ms:], 2)) / (1.0 - c) if Et.shape[1] else 0.0
            tail = CL * (t_e + t_r)
            tail_xi = CLxi * (t_e + t_r)
            if tail <= rtol * max(se + sr, 1e-300) and tail_xi <= rtol * max(xe + xr, 1e-300):
                break
    else:
        raise NumericalError(f"ℓ1 bound: tail above {rtol:g} of the sum after {max_terms} terms "
                             f"(ρ(G) = {rho:.6f})")
    infl = 1.0 + L1_ROUNDING_INFLATION
    sum_e = (se + CL * t_e) * infl
    sum_r = (sr + CL * t_r) * infl
    sup = float(eta) * sum_e + float(s_bar) * sum_r
    sup_xi = (float(eta) * (xe + CLxi * t_e) + float(s_bar) * (xr + CLxi * t_r)) * infl
    return L1Bound(sup_x_r=sup, radius_sq=sup * sup, sup_xi=sup_xi, sum_eps=sum_e,
                   sum_ref=sum_r, terms=j, tail_bound=tail, contraction=c)
