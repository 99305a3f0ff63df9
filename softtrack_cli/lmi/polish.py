"""Polish: for a fixed ``P`` of (35), the smallest multipliers ``γ, ω`` (method.md §7).

For fixed ``P``, with ``S = (1−α)P − GᵀPG ≻ 0`` and ``N = WᵀPW + WᵀPG S⁻¹ GᵀPW``
(``W = [B̃, Ẽ]``), (35) ⇔ ``diag(ωI, γI) ≻ N``; the smallest objective ``γη² + ωs̄²`` follows
from ``γ > λ_max(N_εε)``, ``ω(γ) = λ_max(N_ss + N_sε(γI − N_εε)⁻¹N_εs)`` by a one-dimensional
search (``N`` from the dual form ``(1−α)WᵀM⁻¹W``, ``M = (1−α)Q − GQGᵀ``, when ``Q`` is at
hand). This turns any near-feasible ``P`` (an SCS point) into a certificate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize_scalar

from ..errors import NumericalError
from .closed_loop import ClosedLoop

#: Relative strictness slack δ: ``Q = X + δ' X_I`` with the radius raised by at most this
#: fraction, and the polished ``ω`` (or ``γ``) raised by the same fraction, so that (35) holds
#: strictly with a margin far above rounding (≈ 1e-16 relative).
STRICTNESS_SLACK = 1e-4


@dataclass(frozen=True)
class Polish:
    """Result of :func:`polish`.

    Attributes
    ----------
    gamma, omega : float
        Strictly feasible multipliers (slack included).
    objective : float
        ``γη² + ωs̄²``.
    gamma_min : float
        ``λ_max(N_εε)``: no ``γ`` at or below it is feasible.
    S_min_eig : float
        ``λ_min((1−α)P − GᵀPG)`` (must be > 0).
    """

    gamma: float
    omega: float
    objective: float
    gamma_min: float
    S_min_eig: float


def polish(loop: ClosedLoop, P: np.ndarray, alpha: float, eta: float, s_bar: float, *,
           slack: float = STRICTNESS_SLACK, Q: np.ndarray | None = None) -> Polish:
    """For fixed ``P`` and ``α``, the smallest ``γη² + ωs̄²`` that makes (35) hold.

    With ``S = (1−α)P − GᵀPG`` and ``N = WᵀPW + WᵀPG S⁻¹ GᵀPW`` (``W = [B̃, Ẽ]``), (35) holds
    iff ``S ≻ 0`` and ``diag(ωI, γI) ≻ N``. Given ``Q = P⁻¹``, the same ``N`` is computed in
    the dual form, ``N = (1−α) Wᵀ M⁻¹ W`` with ``M = (1−α)Q − GQGᵀ ≻ 0`` (the Schur
    complement of :func:`~softtrack_cli.lmi.iss_verify.dual_lmi35_matrix`), which avoids the
    cancellation of ``S`` when ``P`` is ill-conditioned (cond 2e8 on the trunk). Then ``γ > λ_max(N_εε)`` and
    ``ω(γ) = λ_max(N_ss + N_sε (γI − N_εε)⁻¹ N_εs)``. The minimum over ``γ`` of
    ``γη² + ω(γ)s̄²`` is found by a bounded scalar search (the function is convex in ``γ``);
    the returned ``ω`` is ``(1 + slack) ω(γ)`` (and ``γ ≥ (1 + slack) λ_max(N_εε)``) so that
    the inequality is strict.

    Parameters
    ----------
    loop : ClosedLoop
    P : (n_ξ, n_ξ) float, symmetric positive definite
    alpha : float in (0, 1)
    eta : float, ≥ 0
        Bound of ``‖ε‖`` (units of the reduced state).
    s_bar : float, ≥ 0
        Largest ``‖s*‖``.
    slack : float, > 0
    Q : (n_ξ, n_ξ) float, symmetric positive definite, optional
        ``P⁻¹``; when given, ``N`` is computed in the dual form (``S_min_eig`` is then
        ``λ_min((1−α)Q − GQGᵀ)``).

    Returns
    -------
    Polish

    Raises
    ------
    NumericalError
        ``S`` (or ``M``) is not positive definite: no ``γ, ω`` can make this ``P`` work at
        this ``α``.
    """
    G, Bt, Et = loop.G, loop.B_tilde, loop.E_tilde
    ms = Bt.shape[1]
    W = np.hstack([Bt, Et])
    if Q is None:
        PG = P @ G
        S = (1.0 - alpha) * P - G.T @ PG
        what = "(1−α)P − GᵀPG"
    else:
        S = (1.0 - alpha) * Q - G @ Q @ G.T
        what = "(1−α)Q − GQGᵀ"
    S = 0.5 * (S + S.T)
    s_min = float(np.linalg.eigvalsh(S)[0])
    try:
        cS = sla.cho_factor(S)
    except np.linalg.LinAlgError:
        s_min = min(s_min, 0.0)
        cS = None
    if cS is None or s_min <= 0:
        raise NumericalError(
            f"polish at α = {alpha:.6g}: {what} is not positive definite "
            f"(λ_min = {s_min:.3e}); this P cannot satisfy (35) at this α")
    if Q is None:
        GPW = PG.T @ W
        Nmat = W.T @ P @ W + GPW.T @ sla.cho_solve(cS, GPW)
    else:
        Nmat = (1.0 - alpha) * (W.T @ sla.cho_solve(cS, W))
    Nmat = 0.5 * (Nmat + Nmat.T)
    Nss, Nse, Nee = Nmat[:ms, :ms], Nmat[:ms, ms:], Nmat[ms:, ms:]
    ne = Nee.shape[0]
    lam_ee = float(np.linalg.eigvalsh(Nee)[-1]) if ne else 0.0
    lam_ss = float(np.linalg.eigvalsh(Nss)[-1]) if ms else 0.0
    g_lo = max(lam_ee, 0.0) * (1.0 + slack) + np.finfo(float).tiny
    scale = max(lam_ee, lam_ss, 1e-300)

    def omega_of(g: float) -> float:
        if ms == 0:
            return 0.0
        if ne == 0:
            return lam_ss
        Z = Nss + Nse @ np.linalg.solve(g * np.eye(ne) - Nee, Nse.T)
        return float(np.linalg.eigvalsh(0.5 * (Z + Z.T))[-1])

    e2, s2 = float(eta) ** 2, float(s_bar) ** 2
    if ne == 0:
        g = 0.0
    elif s2 == 0.0 or ms == 0:
        g = g_lo                                     # ω costs nothing: smallest γ
    elif e2 == 0.0:
        # γ costs nothing: large enough that ω(γ) ≤ (1 + slack) λ_max(N_ss)
        cross = float(np.linalg.norm(Nse, 2)) ** 2
        g = max(g_lo, lam_ee + cross / (slack * max(lam_ss, 1e-300) + 1e-300) + scale * 1e-12)
    else:
        def phi(y: float) -> float:
            gg = g_lo + np.exp(y)
            return gg * e2 + omega_of(gg) * s2
        lo = np.log(max(slack * scale, 1e-300))
        hi = np.log(scale * 1e12 + (s2 / e2) * scale * 1e6)
        res = minimize_scalar(phi, bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-6})
        g = g_lo + float(np.exp(res.x))
    w = omega_of(g) if ne else lam_ss
    omega = (1.0 + slack) * w + slack * scale * 1e-6 if ms else 0.0
    gamma = float(g)
    return Polish(gamma=gamma, omega=float(omega), objective=gamma * e2 + float(omega) * s2,
                  gamma_min=lam_ee, S_min_eig=s_min)

