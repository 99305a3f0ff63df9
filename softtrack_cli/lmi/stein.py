"""The Stein reduction of (35) and the search over α (method.md §7).

**How (35) is solved: an exact reduction to two Stein equations.** For ``P ≻ 0`` and
``R = diag(ωI, γI) ≻ 0``, the Schur complement taken both ways shows that (35) holds iff ::

    Q ≻ Ĝ Q Ĝᵀ + B̃B̃ᵀ/ω + ẼẼᵀ/γ,     Q = P⁻¹,   Ĝ = G/√(1−α),

a *linear* Stein inequality in ``Q``. Its solutions are exactly ``Q ≻ X(α, γ, ω) =
X_s/ω + X_ε/γ``, the sum of the Stein solutions ``X_s = Ĝ X_s Ĝᵀ + B̃B̃ᵀ`` and
``X_ε = Ĝ X_ε Ĝᵀ + ẼẼᵀ`` (the discounted reachability Gramians of the two inputs; needs
``ρ(G)² < 1 − α``, which is why the feasible α form ``(0, 1 − ρ(G)²)``). Both radii (41) are
increasing in ``Q`` (``1/κ = λ_max(C_x Q C_xᵀ)`` tight, ``λ_max(T⁻¹QT⁻ᵀ)`` paper; ``C_x`` the
``x_r`` rows of ``T⁻¹``), and the problem is invariant under ``(P, γ, ω) → (sP, sγ, sω)``, so
the optimum of (35) under either normalisation is ::

    radius²(α) = min_{θ ∈ (0,1)} λ_max(C (s̄² X_s / (1−θ) + η² X_ε / θ) Cᵀ) / α,

``θ = γη²`` and ``1 − θ = ωs̄²`` on the normalised scale, a convex one-dimensional problem for
each α (:class:`SteinEvaluator`). Each α then costs three Stein solves of order ``n_ξ``
(milliseconds at r = 16), not an SDP; the α search (:func:`search_alpha`) is a grid plus a
golden-section refinement. Strictness: ``Q`` gets an extra ``δ X_I`` (``X_I = Ĝ X_I Ĝᵀ + I``,
:func:`stein_q_matrix`), which makes the inequality strict and ``Q`` invertible at a radius
cost of at most the relative slack δ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize_scalar

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import ALPHA_TOL
from ..errors import NumericalError
from .closed_loop import ClosedLoop

#: The α search stays in ``(0, (1 − this) α_max]``. When the slowest mode of G is not excited
#: by ε or s*, the radius keeps falling as α → α_max while P = Q⁻¹ becomes singular there
#: (measured on the trunk: α/α_max = 0.9996, cond(P) = 3e6, and the rounding radius of the
#: rebuilt (35) exceeded its margin); the cap costs at most this fraction of the radius.
ALPHA_EDGE = 0.02
#: Points of the coarse α grid before the golden section: the radius is not proved unimodal
#: in α, so the bracket is taken around the best grid point rather than assumed.
ALPHA_GRID_POINTS = 24
#: Bounds of θ = γη² (normalised) in the inner minimisation: keeps γ and ω finite.
THETA_EDGE = 1e-9
#: Absolute tolerance on θ of the inner (convex) minimisation.
THETA_TOL = 1e-7


def stein_solve(Ghat: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``X = Ĝ X Ĝᵀ + rhs`` (symmetrised), small dense ``Ĝ`` with ``ρ(Ĝ) < 1``."""
    X = sla.solve_discrete_lyapunov(Ghat, rhs)
    return 0.5 * (X + X.T)


@dataclass(frozen=True)
class AlphaPoint:
    """One α of the search: the optimum radius (41) there, its θ and the Gramians."""

    alpha: float
    radius_sq: float          # optimum of the chosen normalisation (η², s̄² included)
    theta: float
    X_s: np.ndarray
    X_e: np.ndarray


class SteinEvaluator:
    """Radius of (41) as a function of α by the Stein reduction (module docstring)."""

    def __init__(self, loop: ClosedLoop, C: np.ndarray, eta: float, s_bar: float) -> None:
        self.loop = loop
        self.C = C
        self.e2, self.s2 = float(eta) ** 2, float(s_bar) ** 2
        self.BB = loop.B_tilde @ loop.B_tilde.T
        self.EE = loop.E_tilde @ loop.E_tilde.T
        self.n_eval = 0

    def gramians(self, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        Gh = self.loop.G / np.sqrt(1.0 - alpha)
        return stein_solve(Gh, self.BB), stein_solve(Gh, self.EE)

    def inner(self, A_s: np.ndarray, A_e: np.ndarray) -> tuple[float, float]:
        """``min_θ λ_max(s̄² A_s/(1−θ) + η² A_e/θ)`` and the minimiser θ."""
        e2, s2 = self.e2, self.s2
        if e2 == 0.0 and s2 == 0.0:
            return 0.0, 0.5
        if s2 == 0.0:
            return e2 * float(np.linalg.eigvalsh(A_e)[-1]), 1.0
        if e2 == 0.0:
            return s2 * float(np.linalg.eigvalsh(A_s)[-1]), 0.0

        def f(t: float) -> float:
            return float(np.linalg.eigvalsh(s2 * A_s / (1.0 - t) + e2 * A_e / t)[-1])

        res = minimize_scalar(f, bounds=(THETA_EDGE, 1.0 - THETA_EDGE), method="bounded",
                              options={"xatol": THETA_TOL})
        return float(res.fun), float(res.x)

    def __call__(self, alpha: float) -> AlphaPoint:
        self.n_eval += 1
        X_s, X_e = self.gramians(alpha)
        C = self.C
        val, theta = self.inner(C @ X_s @ C.T, C @ X_e @ C.T)
        return AlphaPoint(alpha, val / alpha, theta, X_s, X_e)


def stein_q_matrix(ev: SteinEvaluator, pt: AlphaPoint, slack: float
              ) -> tuple[np.ndarray, float, float]:
    """``Q = X_s/ω + X_ε/γ + δ' X_I`` at the optimum θ, and the (γ, ω) it was built for.

    For ``s̄ = 0`` (or ``η = 0``) the free multiplier is chosen so that its term raises the
    radius by at most ``slack`` (it keeps ``Q`` invertible on the states only it reaches).
    """
    C, e2, s2 = ev.C, ev.e2, ev.s2
    lam = lambda X: float(np.linalg.eigvalsh(C @ X @ C.T)[-1])  # noqa: E731
    ls, le = lam(pt.X_s), lam(pt.X_e)
    if e2 > 0 and s2 > 0:
        w_s, w_e = s2 / (1.0 - pt.theta), e2 / pt.theta     # 1/ω, 1/γ with γη² + ωs̄² = 1
    elif e2 > 0:
        w_e = e2
        w_s = slack * w_e * le / max(ls, 1e-300)
    elif s2 > 0:
        w_s = s2
        w_e = slack * w_s * ls / max(le, 1e-300)
    else:
        w_s = w_e = 1.0
    Q0 = w_s * pt.X_s + w_e * pt.X_e
    X_I = stein_solve(ev.loop.G / np.sqrt(1.0 - pt.alpha), np.eye(Q0.shape[0]))
    w_I = slack * lam(Q0) / max(lam(X_I), 1e-300)
    Q = Q0 + w_I * X_I
    return 0.5 * (Q + Q.T), 1.0 / w_e, 1.0 / w_s



def _golden(f: Callable[[float], float], a: float, b: float, tol: float,
            fa_cache: dict[float, float]) -> float:
    """Golden-section search for a minimiser of ``f`` on ``[a, b]`` to width ``tol``."""
    g = (np.sqrt(5.0) - 1.0) / 2.0

    def F(x: float) -> float:
        if x not in fa_cache:
            fa_cache[x] = f(x)
        return fa_cache[x]

    c, d = b - g * (b - a), a + g * (b - a)
    while b - a > tol:
        if F(c) < F(d):
            b, d = d, c
            c = b - g * (b - a)
        else:
            a, c = c, d
            d = a + g * (b - a)
    return min([a, b, c, d], key=F)



def search_alpha(radius: Callable[[float], float], a_max: float, alpha: float | None,
                  alpha_tol: float, cache: dict[float, float] | None = None) -> float:
    """The α minimising ``radius``: grid over ``(0, α_max)`` then golden section (a given
    α is evaluated once). ``cache`` (optional, filled in) receives every ``α ↦ radius``."""
    if cache is None:
        cache = {}
    if alpha is not None:
        cache[float(alpha)] = radius(float(alpha))
        return float(alpha)
    k = ALPHA_GRID_POINTS
    top = a_max * (1.0 - ALPHA_EDGE)
    grid = [top * (i + 1) / k for i in range(k)]
    vals = []
    for a in grid:
        cache[a] = radius(a)
        vals.append(cache[a])
    i = int(np.argmin(vals))
    lo = grid[i - 1] if i > 0 else top * 1e-3 / k
    hi = grid[i + 1] if i < k - 1 else top
    if not np.isfinite(vals[i]):
        raise NumericalError("certify: the radius is infinite at every α of the grid")
    return _golden(radius, lo, hi, alpha_tol * a_max, cache)
