"""Stage ``certify``: ISS of the whole loop and the invariant manifold (method.md §7, §9).

Closed loop (22)–(24). With ``ξ = (z, e_o) = (e_t, x_r*, x_i, e_ox, e_oD)`` ∈ R^{n_ξ}
(``n_ξ = 2r + p_t + r + N``) ::

    ξ⁺ = G ξ + B̃ s* + Ẽ ε,
    G  = [[A_c − B̄ K_c, B_e], [0, A_o − K_o C_o]],   B̃ = [B_s; 0],   Ẽ = [B_ε; [B_r⊥; 0]],

``B_e e_o = B̄ (L e_ox + (d_u − d̂_u))`` (method.md §6), ``B_s = [B_r N_ff − B_r*; B_r*; 0]``.

ISS (34)–(35): ``P ≻ 0``, ``α ∈ (0, 1)``, ``γ, ω > 0`` with ``W = [B̃, Ẽ]``, ``Θ = [G, W]`` ::

    Θᵀ P Θ − diag((1−α) P, ω I, γ I) ≺ 0                                              (35)

then ``ξᵀPξ`` enters and stays below ``(γη² + ω‖s*‖²)/α`` (36), and with ``T`` of (37)
(``ζ = (x_r, x_r*, x_i, e_o) ↦ ξ``, ``ξ = T ζ``) the reduced state obeys (41)
``‖x_r‖² ≤ (γη² + ωs̄²) / (κ α)`` where ``TᵀPT ⪰ κ N``: ``N = I`` is the paper's
normalisation (``κ = λ_min(TᵀPT)``), ``N = diag(I_r, 0)`` the tight one (method.md §7).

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
each α. Each α then costs three Stein solves of order ``n_ξ`` (milliseconds at r = 16), not
an SDP; the α search is a grid plus a golden-section refinement. Strictness: ``Q`` gets an
extra ``δ X_I`` (``X_I = Ĝ X_I Ĝᵀ + I``), which makes the inequality strict and ``Q``
invertible at a radius cost of at most the relative :data:`STRICTNESS_SLACK`.

The SDP of (35) itself is still offered (``solver="clarabel" | "scs" | "cvxopt"``: one SDP per
α of the golden-section search); the tests check it against the reduction. Whatever the
source of ``P``, the certificate is made by the same two steps:

- **polish** (method.md §7): for fixed ``P``, with ``S = (1−α)P − GᵀPG ≻ 0`` and
  ``N = WᵀPW + WᵀPG S⁻¹ GᵀPW``, (35) ⇔ ``diag(ωI, γI) ≻ N``; the smallest objective
  ``γη² + ωs̄²`` follows from ``γ > λ_max(N_εε)``,
  ``ω(γ) = λ_max(N_ss + N_sε(γI − N_εε)⁻¹N_εs)`` by a one-dimensional search (``N`` from the
  dual form ``(1−α)WᵀM⁻¹W``, ``M = (1−α)Q − GQGᵀ``, when ``Q`` is at hand). This turns any
  near-feasible ``P`` (an SCS point) into a certificate. **Back-off**: a polished point sits
  on the boundary of (35) up to its relative slack, which rounding can eat; so the Stein
  multipliers of ``Q = X_s/ω + X_ε/γ + δ'X_I`` (strict by ``δ'X_I``) are kept as a second
  candidate, both are re-verified, and the proved one with the smaller ``γη² + ωs̄²`` is
  kept (``info["multipliers"]``, ``info["backoff"]``). If neither is proved, the slacks grow
  (:data:`SLACK_RETRY_FACTORS`), then the next best α of the search is tried (an α where
  no proof succeeds is an infeasible point, ``info["alpha_candidates"]``);
- **re-verification** (method.md §9): (35) assembled again from the stored ``P, α, γ, ω``
  and the stored gains with rounding-error radii (:class:`~softtrack_cli.lmi.verify.Bounded`),
  proved ``≺ −margin·I`` by Rump's Cholesky criterion and checked by eigenvalues; the
  normalisations ``TᵀPT − κN ≻ 0`` proved the same way. The equivalent dual form in the
  stored ``Q = P⁻¹`` (:func:`dual_lmi35_matrix`, ``κ CQCᵀ ≺ I``, ``Q ≻ 0``) is checked as
  well: when the optimal α sits near ``1 − ρ(G)²`` (a slow mode of ``G`` that ε and s* do not
  excite), ``P`` is ill-conditioned (cond 3e6 on the trunk at r = 16), the entries of
  ``ΘᵀPΘ`` and ``(1−α)P`` cancel, and the rounding radius of (35) from ``P`` exceeds its
  margin, while the dual form has no such cancellation. The certificate says which form
  carried the proof (``info["proof_form"]``, :attr:`ISSVerification.proof`).

Beside (35), the ℓ1 bound :func:`l1_bound`: for a start at rest, ``‖ε_k‖ ≤ η`` and
``‖s*_k‖ ≤ s̄``, ``sup_k ‖x_r,k‖ ≤ η Σ_j ‖C_x G^j Ẽ‖ + s̄ Σ_j ‖C_x G^j B̃‖`` (truncated with a
tail bound). (35) covers any start (the loop converges to the manifold (36) and stays in
it); the ℓ1 bound covers a start at rest only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize_scalar

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import ALPHA_TOL, VERIFY_MARGIN_REL
from ..errors import InputError, NumericalError
from .loop import LoopDesign
from .observer import orthonormal_complement
from .verify import Bounded, LMICheck, check_lmi, one_minus

# ----------------------------------------------------------------------------------------
# Tolerances, each with its reason
# ----------------------------------------------------------------------------------------
#: The α search stays in ``(0, (1 − this) α_max]``. When the slowest mode of G is not excited
#: by ε or s*, the radius keeps falling as α → α_max while P = Q⁻¹ becomes singular there
#: (measured on the trunk: α/α_max = 0.9996, cond(P) = 3e6, and the rounding radius of the
#: rebuilt (35) exceeded its margin); the cap costs at most this fraction of the radius.
ALPHA_EDGE = 0.02
#: Points of the coarse α grid before the golden section: the radius is not proved unimodal
#: in α, so the bracket is taken around the best grid point rather than assumed.
ALPHA_GRID_POINTS = 24
#: Relative strictness slack δ: ``Q = X + δ' X_I`` with the radius raised by at most this
#: fraction, and the polished ``ω`` (or ``γ``) raised by the same fraction, so that (35) holds
#: strictly with a margin far above rounding (≈ 1e-16 relative).
STRICTNESS_SLACK = 1e-4
#: Slack factors tried in turn when a re-check fails (the margin grows with the slack).
SLACK_RETRY_FACTORS = (1.0, 10.0, 100.0)
#: At most this many α are tried for a proof (best radius first): an α where the re-check or
#: the polish fails (near α_max, P = Q⁻¹ is near singular) is an infeasible point, not an error.
ALPHA_PROOF_CANDIDATES = 6
#: Fallback α candidates are at least this fraction of α_max apart (the golden-section points
#: cluster around the failed best α and would fail alike).
ALPHA_CANDIDATE_SPACING = 0.02
#: Normalisation slack: ``Q = P⁻¹`` is scaled so that ``λ_max(C Q Cᵀ) = 1/(1 + this)``
#: (``TᵀPT ≻ N``), and a claimed ``κ`` is ``(1 − this)`` times the computed one; multiplied
#: by the retry factor with the strictness slack. It must beat the rounding of ``C Q Cᵀ``,
#: ~n u ‖Q‖ (measured on the trunk: 6e-9, since ``C_x`` adds the large e_t and x_r* blocks
#: of Q that cancel), and stays far below any radius that matters.
NORMALISATION_SLACK = 1e-7
#: Bounds of θ = γη² (normalised) in the inner minimisation: keeps γ and ω finite.
THETA_EDGE = 1e-9
#: Absolute tolerance on θ of the inner (convex) minimisation.
THETA_TOL = 1e-7
#: The authors' toolbox certificate (``tracking_stability.m``): fixed α, ω, γ, feasibility
#: only (method.md §6).
TOOLBOX_ALPHA, TOOLBOX_OMEGA, TOOLBOX_GAMMA = 0.05, 1.0, 7.0
#: The ℓ1 sum stops when the rigorous tail bound is below this fraction of the partial sum.
L1_TAIL_RTOL = 1e-6
#: Hard limit of terms of the ℓ1 sum (ρ(G) = 0.999 needs about 1.4e4 terms for 1e-6).
L1_MAX_TERMS = 200_000
#: The contraction norm of the tail bound is built for ρ̄ = ρ(G) + this × (1 − ρ(G)).
L1_CONTRACTION_GAP = 0.5
#: Relative inflation of the floating-point ℓ1 sums to cover their own rounding
#: (≤ terms × u ≈ 2e-11 for 2e5 terms).
L1_ROUNDING_INFLATION = 1e-10

NORMALISATIONS = ("tight", "paper")
VARIANTS = ("optimise", "fixed")
STEIN = "stein"


# ----------------------------------------------------------------------------------------
# The closed loop (22)–(24), (37)
# ----------------------------------------------------------------------------------------
class ClosedLoop(NamedTuple):
    """The matrices of (22)–(24) and (37).

    Attributes
    ----------
    G : (n_ξ, n_ξ) float
        State matrix on ``ξ = (e_t, x_r*, x_i, e_ox, e_oD)``.
    B_tilde : (n_ξ, m_s) float
        Input of ``s*``.
    E_tilde : (n_ξ, n_ε) float
        Input of ``ε``.
    T : (n_ξ, n_ξ) float
        (37): ``ξ = T ζ``, ``ζ = (x_r, x_r*, x_i, e_o)`` (``e_t = x_r − x_r*``).
    """

    G: np.ndarray
    B_tilde: np.ndarray
    E_tilde: np.ndarray
    T: np.ndarray


def _bblock(rows: list[list[Bounded]]) -> Bounded:
    return Bounded(np.block([[b.mid for b in row] for row in rows]),
                   np.block([[b.rad for b in row] for row in rows]))


def _zero(shape: tuple[int, int]) -> Bounded:
    return Bounded.exact(np.zeros(shape))


def _uncertainty_basis(design: LoopDesign, uncertainty: str) -> np.ndarray:
    B_r = np.asarray(design.reduced.B, float)
    if uncertainty == "complement":
        return orthonormal_complement(B_r)
    if uncertainty == "full":
        return np.eye(design.r)
    raise InputError(f"uncertainty must be 'complement' or 'full', got {uncertainty!r}")


def _closed_loop_bounded(design: LoopDesign, uncertainty: str = "complement"
                         ) -> tuple[Bounded, Bounded, Bounded]:
    """``G, B̃, Ẽ`` of (22)–(24) computed from the stored matrices, with error radii."""
    X = Bounded.exact
    A_r, B_r = X(design.reduced.A), X(design.reduced.B)
    C_t = X(design.reduced.C_t)
    A_s, B_s, C_s = X(design.A_s), X(design.B_s), X(design.C_s)
    L, L_star, L_i = X(design.L), X(design.L_star), X(design.L_i)
    r, m, p_t = design.r, design.m, design.p_t
    n_o = design.n_observer
    N = n_o - r
    ms = design.B_s.shape[1]
    Bperp = X(_uncertainty_basis(design, uncertainty))
    ne = Bperp.shape[1]
    BL = B_r @ L
    Be_top = [BL, B_r, _zero((r, N - m))] if N > m else [BL, B_r]
    A_err = X(design.A_o) - X(design.K_o) @ X(design.C_o)
    if design.follows_model:
        # ξ = (e_t, x_i, e_o): the reference generator x_r* is outside the loop and s* does
        # not enter it (method.md §6b)
        nz = r + p_t
        G = _bblock([[A_r - BL, -(B_r @ L_i)] + Be_top,
                     [C_t, X(np.eye(p_t)), _zero((p_t, n_o))],
                     [_zero((n_o, nz)), A_err]])
        Bt = _zero((nz + n_o, 0))
        Et = _bblock([[Bperp], [_zero((p_t, ne))], [Bperp], [_zero((N, ne))]])
        return G, Bt, Et
    # A_c − B̄ K_c with K_c = [L, L + L*, L_i]
    row_e = [A_r - BL, (A_r - A_s) - B_r @ (L + L_star), -(B_r @ L_i)]
    row_s = [_zero((r, r)), A_s, _zero((r, p_t))]
    row_i = [C_t, C_t - C_s, X(np.eye(p_t))]
    # B_e = [[B_r L, B̃_r], 0, 0], B̃_r = [B_r, 0, …, 0]
    nz = 2 * r + p_t
    G = _bblock([row_e + Be_top,
                 row_s + [_zero((r, n_o))],
                 row_i + [_zero((p_t, n_o))],
                 [_zero((n_o, nz)), A_err]])
    top = -B_s if design.feedforward is None else B_r @ X(design.feedforward) - B_s
    Bt = _bblock([[top], [B_s], [_zero((p_t, ms))], [_zero((n_o, ms))]])
    Et = _bblock([[Bperp], [_zero((r + p_t, ne))], [Bperp], [_zero((N, ne))]])
    return G, Bt, Et


def _n_xi(design: LoopDesign) -> int:
    """States of ξ: ``2r + p_t + n_o`` (``r + p_t + n_o`` without the reference generator)."""
    return (1 if design.follows_model else 2) * design.r + design.p_t + design.n_observer


def transformation_T(design: LoopDesign) -> np.ndarray:
    """``T`` of (37): ``(x_r, x_r*, x_i, e_o) ↦ (e_t, x_r*, x_i, e_o)``, (n_ξ, n_ξ), exact.

    The identity for the model-following law: its ξ has no ``x_r*`` (method.md §6b).
    """
    r = design.r
    T = np.eye(_n_xi(design))
    if not design.follows_model:
        T[:r, r:2 * r] = -np.eye(r)
    return T


def reduced_state_rows(design: LoopDesign) -> np.ndarray:
    """``C_x`` (r, n_ξ): ``x_r = e_t + x_r* = C_x ξ`` (the ``x_r`` rows of ``T⁻¹``).

    For the model-following law, the ``e_t`` rows: ``x_r = e_t + x_r*`` with ``x_r*`` the
    known reference state, bounded apart (:func:`certify_iss`, ``reference_state_bound``).
    """
    r = design.r
    C = np.zeros((r, _n_xi(design)))
    C[:, :r] = np.eye(r)
    if not design.follows_model:
        C[:, r:2 * r] = np.eye(r)
    return C


def build_closed_loop(design: LoopDesign, *, uncertainty: str = "complement") -> ClosedLoop:
    """The closed loop of controller and observer (22)–(24) and ``T`` of (37).

    Parameters
    ----------
    design : LoopDesign
    uncertainty : {"complement", "full"}
        ``ε`` enters through ``B_r⊥`` (the paper's (8)) or as the whole residual (identity).
        Must match the one used by stage ``bound`` for η.

    Returns
    -------
    ClosedLoop
        ``(G, B̃, Ẽ, T)``.
    """
    G, Bt, Et = _closed_loop_bounded(design, uncertainty)
    return ClosedLoop(G.mid, Bt.mid, Et.mid, transformation_T(design))


def reference_state_gain(design: LoopDesign, *, rtol: float = 1e-12) -> float:
    """``Σ_j ‖A_r^j B_r‖₂``: ``‖x_r*,k‖ ≤ s̄`` times it for any reference with ``‖s*‖ ≤ s̄`` from
    rest (the model-following law's reference generator, method.md §6b).

    The sum is truncated when the terms fall below ``rtol`` of the first, and the rest bounded
    through a power ``q`` with ``θ = ‖A_r^q‖₂ < 1``: ``Σ_{j≥J} ≤ Σ_{i<q} ‖A_r^{J+i} B_r‖/(1 − θ)``.
    """
    A = np.asarray(design.reduced.A, float)
    X = np.asarray(design.reduced.B, float)
    total, first = 0.0, None
    for _ in range(1_000_000):
        t = float(np.linalg.norm(X, 2))
        first = t if first is None else first
        total += t
        X = A @ X
        if t <= rtol * first:
            break
    P, q, theta = A.copy(), 1, float(np.linalg.norm(A, 2))
    while theta >= 1.0 and q < 100_000:
        P, q = P @ A, q + 1
        theta = float(np.linalg.norm(P, 2))
    rest = 0.0
    for _ in range(q):
        rest += float(np.linalg.norm(X, 2))
        X = A @ X
    return total + rest / (1.0 - theta)


def spectral_radius(A: np.ndarray) -> float:
    """``max |λ(A)|`` of a small dense matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


# ----------------------------------------------------------------------------------------
# (35) rebuilt and verified
# ----------------------------------------------------------------------------------------
def _symmetrised(b: Bounded) -> Bounded:
    """``(M + Mᵀ)/2`` of a computed matrix whose exact value is symmetric (exactly symmetric
    midpoint; the exact matrix stays inside the radius)."""
    mid = 0.5 * (b.mid + b.mid.T)
    rad = 0.5 * (b.rad + b.rad.T) + np.abs(0.5 * (b.mid - b.mid.T))
    rad = 2.0 * (rad + 2.0 ** -53 * np.abs(mid)) + 2.0 ** -1074
    rad = np.maximum(rad, rad.T)
    return Bounded(mid, rad)


def lmi35_matrix(design: LoopDesign, P: np.ndarray, alpha: float, gamma: float, omega: float,
                 *, uncertainty: str = "complement") -> Bounded:
    """The matrix of (35), ``ΘᵀPΘ − diag((1−α)P, ωI, γI)``, from the stored values.

    ``Θ = [G, B̃, Ẽ]`` is computed again from the gains of ``design`` (with error radii), so
    a proof covers the loop of the stored gains, not a copy of ``G``.

    Parameters
    ----------
    design : LoopDesign
    P : (n_ξ, n_ξ) float, exactly symmetric
    alpha, gamma, omega : float

    Returns
    -------
    Bounded, (n_ξ + m_s + n_ε) square, exactly symmetric midpoint
    """
    P = np.asarray(P, float)
    if not np.array_equal(P, P.T):
        raise InputError("(35): P must be exactly symmetric")
    G, Bt, Et = _closed_loop_bounded(design, uncertainty)
    Theta = _bblock([[G, Bt, Et]])
    Pb = Bounded.exact(P)
    quad = _symmetrised(Theta.T @ (Pb @ Theta))
    n = P.shape[0]
    ms, ne = Bt.shape[1], Et.shape[1]
    oneP = Pb * one_minus(alpha)                      # elementwise: exactly symmetric
    D_mid = sla.block_diag(oneP.mid, omega * np.eye(ms), gamma * np.eye(ne))
    D_rad = sla.block_diag(oneP.rad, np.zeros((ms, ms)), np.zeros((ne, ne)))
    if D_mid.shape[0] != n + ms + ne:
        raise InputError("(35): P does not match the loop's size")
    return quad - Bounded(D_mid, D_rad)


def _row_scaled(b: Bounded) -> Bounded:
    """``D M D`` with ``D_jj = 2^{−round(log₂ √|M_jj|)}``: exact in binary64 (powers of two),
    a congruence (so ``D M D ≺ 0 ⇔ M ≺ 0``), with every diagonal entry in ``[1/2, 2]`` in
    modulus; a margin of ``D M D`` is then relative to each row of ``M``."""
    d = np.abs(np.diag(b.mid))
    with np.errstate(divide="ignore"):
        e = np.where(d > 0, -np.round(0.5 * np.log2(np.where(d > 0, d, 1.0))), 0.0)
    D = np.exp2(e)
    S = D[:, None] * D[None, :]
    return Bounded(b.mid * S, b.rad * S)


def normalisation_matrix(design: LoopDesign, P: np.ndarray, kappa: float,
                         normalisation: str) -> Bounded:
    """``κ N − TᵀPT`` (to be proved ``≺ 0``): ``N = diag(I_r, 0)`` (tight) or ``I`` (paper)."""
    T = Bounded.exact(transformation_T(design))
    TPT = _symmetrised(T.T @ (Bounded.exact(np.asarray(P, float)) @ T))
    n = P.shape[0]
    Nm = np.zeros((n, n))
    if normalisation == "tight":
        Nm[:design.r, :design.r] = np.eye(design.r)
    elif normalisation == "paper":
        Nm = np.eye(n)
    else:
        raise InputError(f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}")
    return Bounded.exact(float(kappa) * Nm) - TPT


def dual_lmi35_matrix(design: LoopDesign, Q: np.ndarray, alpha: float, gamma: float,
                      omega: float, *, uncertainty: str = "complement") -> Bounded:
    """The dual form of (35) in ``Q = P⁻¹``, times ``1 − α``:
    ``G Q Gᵀ + (1−α)(B̃B̃ᵀ/ω + ẼẼᵀ/γ) − (1−α) Q``.

    For ``Q ≻ 0``, ``γ, ω > 0`` it is ``≺ 0`` iff (35) holds with ``P = Q⁻¹`` (the Schur
    complement of ``[[−diag((1−α)P, ωI, γI), Θᵀ], [Θ, −Q]]`` taken both ways). Unlike (35)
    from ``P``, it has no cancellation between large entries when ``P`` is ill-conditioned
    (``Q`` is bounded by the Gramians), so its rounding radius stays far below its margin.

    Returns
    -------
    Bounded, (n_ξ, n_ξ), exactly symmetric midpoint
    """
    Q = np.asarray(Q, float)
    if not np.array_equal(Q, Q.T):
        raise InputError("dual (35): Q must be exactly symmetric")
    G, Bt, Et = _closed_loop_bounded(design, uncertainty)
    Qb = Bounded.exact(Q)
    a1 = one_minus(alpha)
    inv_g = Bounded(np.asarray(1.0 / gamma), np.asarray(2.0 * 2.0 ** -53 / gamma))
    GQG = _symmetrised(G @ (Qb @ G.T))
    EE = _symmetrised(Et @ Et.T) * inv_g
    if Bt.shape[1] == 0:        # no reference input (the model-following error loop): no ω
        return GQG + EE * a1 - Qb * a1
    inv_w = Bounded(np.asarray(1.0 / omega), np.asarray(2.0 * 2.0 ** -53 / omega))
    BB = _symmetrised(Bt @ Bt.T) * inv_w
    return GQG + (BB + EE) * a1 - Qb * a1


def dual_normalisation_matrix(design: LoopDesign, Q: np.ndarray, kappa: float,
                              normalisation: str) -> Bounded:
    """``κ C Q Cᵀ − I`` (to be proved ``≺ 0``), ``C = C_x`` (tight) or ``T⁻¹`` (paper):
    equivalent to ``TᵀPT ≻ κ N`` for ``P = Q⁻¹``."""
    if normalisation == "tight":
        C = reduced_state_rows(design)
    elif normalisation == "paper":
        C = np.linalg.inv(transformation_T(design))            # exact: entries 0, ±1
    else:
        raise InputError(f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}")
    Cb = Bounded.exact(C)
    CQC = _symmetrised(Cb @ (Bounded.exact(np.asarray(Q, float)) @ Cb.T))
    k = Bounded.exact(np.asarray(float(kappa)))
    return CQC * k - Bounded.exact(np.eye(C.shape[0]))


@dataclass(frozen=True)
class ISSVerification:
    """Re-checks of one certificate from its stored values (method.md §9).

    Two equivalent forms are checked, each with the eigenvalue check and Rump's proof:

    - *primal*: (35) rebuilt from the stored ``P`` (``lmi``), ``TᵀPT − κN ≻ 0`` (``tight``,
      ``paper``);
    - *dual*: :func:`dual_lmi35_matrix` from the stored ``Q`` (``dual_lmi``), ``Q ≻ 0``
      (``dual_pd``), ``κ CQCᵀ ≺ I`` (``dual_tight``, ``dual_paper``). It proves (35) for the
      exact ``P = Q⁻¹`` (the stored ``P`` is its float64 value).

    Attributes
    ----------
    lmi, tight, paper : LMICheck
    dual_lmi, dual_pd, dual_tight, dual_paper : LMICheck or None
    margin : float
        Margin required of (35) and of its dual form, relative to each row (both matrices
        are scaled exactly by powers of two to a unit-size diagonal first).
    """

    lmi: LMICheck
    tight: LMICheck
    paper: LMICheck
    margin: float
    dual_lmi: LMICheck | None = None
    dual_pd: LMICheck | None = None
    dual_tight: LMICheck | None = None
    dual_paper: LMICheck | None = None

    def passed(self, normalisation: str) -> bool:
        """(35) and the normalisation ``normalisation`` proved in one of the two forms."""
        return self.form(normalisation) is not None

    def form(self, normalisation: str) -> str | None:
        """``"primal"``, ``"dual"`` (the first that passed rigorously) or ``None``."""
        norm = self.tight if normalisation == "tight" else self.paper
        if self.lmi.passed and norm.passed:
            return "primal"
        if self.dual_lmi is not None:
            dn = self.dual_tight if normalisation == "tight" else self.dual_paper
            if self.dual_lmi.passed and self.dual_pd.passed and dn.passed:
                return "dual"
        return None

    @property
    def proof(self) -> str:
        """Which proof of (35) passed, in words."""
        if self.lmi.rump.passed:
            return "rump-cholesky on (35) from P"
        if self.dual_lmi is not None and self.dual_lmi.rump.passed and self.dual_pd.rump.passed:
            return "rump-cholesky on the dual form of (35) from Q = P⁻¹"
        if self.lmi.eigenvalue.passed or (self.dual_lmi is not None
                                          and self.dual_lmi.eigenvalue.passed):
            return "eigenvalue only"
        return "none"


def verify_iss(design: LoopDesign, P: np.ndarray, alpha: float, gamma: float, omega: float,
               kappa_tight: float, kappa_paper: float, *, Q: np.ndarray | None = None,
               uncertainty: str = "complement",
               margin_rel: float = VERIFY_MARGIN_REL) -> ISSVerification:
    """Re-verify (35) and both normalisations from stored ``P (, Q), α, γ, ω, κ`` and gains.

    Parameters
    ----------
    design : LoopDesign
    P : (n_ξ, n_ξ) float, exactly symmetric
    alpha, gamma, omega : float
    kappa_tight, kappa_paper : float
        Claimed ``TᵀPT ⪰ κ_tight diag(I_r, 0)`` and ``TᵀPT ⪰ κ_paper I``.
    Q : (n_ξ, n_ξ) float, exactly symmetric, optional
        ``P⁻¹`` as stored; when given, the dual form is checked too.
    margin_rel : float
        Margin of (35) (and of its dual form) relative to each row.

    Returns
    -------
    ISSVerification
    """
    M = _row_scaled(lmi35_matrix(design, P, alpha, gamma, omega, uncertainty=uncertainty))
    margin = float(margin_rel)
    lmi = check_lmi("(35), row-scaled", M, margin)
    tight = check_lmi("T'PT >= kappa diag(I_r, 0)",
                      normalisation_matrix(design, P, kappa_tight, "tight"), 0.0)
    paper = check_lmi("T'PT >= kappa I", normalisation_matrix(design, P, kappa_paper, "paper"),
                      0.0)
    extra: dict = {}
    if Q is not None:
        Dm = _row_scaled(dual_lmi35_matrix(design, Q, alpha, gamma, omega,
                                           uncertainty=uncertainty))
        extra = dict(
            dual_lmi=check_lmi("dual (35) in Q, row-scaled", Dm, margin),
            dual_pd=check_lmi("Q > 0", _row_scaled(-Bounded.exact(np.asarray(Q, float))), 0.0),
            dual_tight=check_lmi("kappa C_x Q C_x' < I",
                                 dual_normalisation_matrix(design, Q, kappa_tight, "tight"), 0.0),
            dual_paper=check_lmi("kappa T^-1 Q T^-T < I",
                                 dual_normalisation_matrix(design, Q, kappa_paper, "paper"), 0.0))
    return ISSVerification(lmi=lmi, tight=tight, paper=paper, margin=margin, **extra)


# ----------------------------------------------------------------------------------------
# Polish: for fixed P, the smallest γ, ω (method.md §7)
# ----------------------------------------------------------------------------------------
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
    complement of :func:`dual_lmi35_matrix`), which avoids the cancellation of ``S`` when
    ``P`` is ill-conditioned (cond 2e8 on the trunk). Then ``γ > λ_max(N_εε)`` and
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


# ----------------------------------------------------------------------------------------
# The Stein reduction of (35)
# ----------------------------------------------------------------------------------------
def _stein(Ghat: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``X = Ĝ X Ĝᵀ + rhs`` (symmetrised)."""
    X = sla.solve_discrete_lyapunov(Ghat, rhs)
    return 0.5 * (X + X.T)


@dataclass(frozen=True)
class _AlphaPoint:
    alpha: float
    radius_sq: float          # optimum of the chosen normalisation (η², s̄² included)
    theta: float
    X_s: np.ndarray
    X_e: np.ndarray


class _SteinEvaluator:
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
        return _stein(Gh, self.BB), _stein(Gh, self.EE)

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

    def __call__(self, alpha: float) -> _AlphaPoint:
        self.n_eval += 1
        X_s, X_e = self.gramians(alpha)
        C = self.C
        val, theta = self.inner(C @ X_s @ C.T, C @ X_e @ C.T)
        return _AlphaPoint(alpha, val / alpha, theta, X_s, X_e)


def _q_matrix(ev: _SteinEvaluator, pt: _AlphaPoint, slack: float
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
    X_I = _stein(ev.loop.G / np.sqrt(1.0 - pt.alpha), np.eye(Q0.shape[0]))
    w_I = slack * lam(Q0) / max(lam(X_I), 1e-300)
    Q = Q0 + w_I * X_I
    return 0.5 * (Q + Q.T), 1.0 / w_e, 1.0 / w_s


def _inverse_spd(Q: np.ndarray) -> np.ndarray:
    try:
        c = sla.cho_factor(Q)
    except np.linalg.LinAlgError as exc:
        raise NumericalError(f"certify: the Stein solution Q is not positive definite ({exc}); "
                             "the loop is at the edge of stability") from exc
    P = sla.cho_solve(c, np.eye(Q.shape[0]))
    return 0.5 * (P + P.T)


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


# ----------------------------------------------------------------------------------------
# The ℓ1 impulse-response bound
# ----------------------------------------------------------------------------------------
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
    Pi = _stein(G.T / rb, np.eye(G.shape[0]))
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


# ----------------------------------------------------------------------------------------
# The certificate
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ISSCertificate:
    """The ISS certificate (35)–(41) of one loop design, and how it was verified.

    Attributes
    ----------
    feasible : bool
        A ``P`` satisfying (35) was found (``ρ(G) < 1`` is necessary).
    reason : str
        Why the certificate fails (empty when :attr:`certified`).
    variant : {"optimise", "fixed"}
    normalisation : {"tight", "paper"}
        The one the verdict radius uses.
    solver : str
        ``"stein"`` (the exact reduction) or the SDP solver used.
    eta : float
        ``η``, bound of ``‖ε‖`` on the workspace (reduced-state units).
    s_bar : float
        Largest ``‖s*‖`` of the reference set (units of ``s*``).
    spectral_radius_G : float
        ``ρ(G)`` of the reduced loop (22).
    alpha_max : float
        ``1 − ρ(G)²``: the feasible α of (35) lie in ``(0, alpha_max)``.
    P : (n_ξ, n_ξ) float or None
        Exactly symmetric; the float64 value of ``Q⁻¹``.
    Q : (n_ξ, n_ξ) float or None
        Exactly symmetric, ``≈ P⁻¹``; the dual form of the proof is about ``V = ξᵀQ⁻¹ξ``
        with the exact inverse of this stored ``Q``.
    alpha, gamma, omega : float
        (35).
    kappa_tight, kappa_paper : float
        Proved ``TᵀPT ⪰ κ_tight diag(I_r, 0)`` and ``TᵀPT ⪰ κ_paper I``.
    radius_sq : float
        (41), the verdict radius: ``(γη² + ωs̄²)/(κ α)`` with the chosen normalisation's κ;
        bounds ``‖x_r‖²`` on the invariant manifold (36) (state units squared).
    radius_sq_tight, radius_sq_paper : float
        (41) from the stored ``P`` with each normalisation (``tight ≤ paper`` always).
    radius_sq_paper_optimised : float or None
        The optimum of (41) under the paper's normalisation (its own P and α), computed by
        the Stein reduction when the tight one is used (informative, not re-verified).
    workspace_level : float or None
        ``c``: ``‖x_r‖² < c`` on the workspace where η was measured.
    percent_of_workspace : float or None
        ``100 radius_sq / c`` (paper: 3.87 %, (60)).
    verification : ISSVerification or None
    l1 : L1Bound or None
        The ℓ1 bound for a start at rest.
    n_evaluations : int
        Stein evaluations (three Stein solves each) or SDP solves of the α search.
    alpha_tol : float
    wall_time_s : float, s
    info : dict
    """

    feasible: bool
    reason: str
    variant: str
    normalisation: str
    solver: str
    eta: float
    s_bar: float
    spectral_radius_G: float
    alpha_max: float
    P: np.ndarray | None = None
    Q: np.ndarray | None = None
    alpha: float = float("nan")
    gamma: float = float("nan")
    omega: float = float("nan")
    kappa_tight: float = float("nan")
    kappa_paper: float = float("nan")
    radius_sq: float = float("inf")
    radius_sq_tight: float = float("inf")
    radius_sq_paper: float = float("inf")
    radius_sq_paper_optimised: float | None = None
    workspace_level: float | None = None
    percent_of_workspace: float | None = None
    verification: ISSVerification | None = None
    l1: L1Bound | None = None
    n_evaluations: int = 0
    alpha_tol: float = ALPHA_TOL
    wall_time_s: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def proved(self) -> bool:
        """(35) and the chosen normalisation passed the rigorous (and eigenvalue) checks."""
        if not self.feasible or self.verification is None:
            return False
        return self.verification.passed(self.normalisation)

    @property
    def certified(self) -> bool:
        """Proved, and the manifold (41) is inside the workspace: ``radius_sq < c``."""
        return (self.proved and self.workspace_level is not None
                and self.radius_sq < self.workspace_level)


def _fail(reason: str, **kw) -> ISSCertificate:
    return ISSCertificate(feasible=False, reason=reason, **kw)


def certify_iss(
    design: LoopDesign,
    eta: float,
    s_bar: float,
    *,
    workspace_level: float | None = None,
    alpha: float | None = None,
    alpha_tol: float = ALPHA_TOL,
    normalisation: str = "tight",
    variant: str = "optimise",
    uncertainty: str = "complement",
    solver: str = STEIN,
    solver_options: dict | None = None,
    margin: float = VERIFY_MARGIN_REL,
    with_l1: bool = True,
    reference_state_bound: float | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> ISSCertificate:
    """Certify ISS of the loop (35) and the invariant manifold (41) (method.md §7, §6b).

    Parameters
    ----------
    design : LoopDesign
    eta : float, ≥ 0
        ``η = max ‖ε_k‖`` from stage ``bound`` (reduced-state units).
    s_bar : float, ≥ 0
        Largest ``‖s*‖`` of the reference set (units of ``s*``: tracked outputs for the
        ``decoupled`` reference model, N for ``plant``).
    workspace_level : float, optional
        ``c`` of stage ``bound`` (``‖x_r‖² < c`` on the workspace); the verdict needs it.
    alpha : float, optional
        Fixed α (no search). ``None``: search ``(0, 1 − ρ(G)²)``.
    alpha_tol : float
        Tolerance of the α search, relative to ``1 − ρ(G)²``.
    normalisation : {"tight", "paper"}
        ``TᵀPT ⪰ diag(I_r, 0)`` (default, never worse) or the paper's ``TᵀPT ⪰ I``.
    variant : {"optimise", "fixed"}
        Minimise ``γη² + ωs̄²`` then the radius over α, or the authors' toolbox check:
        ``α = 0.05, ω = 1, γ = 7`` fixed, feasibility only (``P`` the largest feasible one).
    uncertainty : {"complement", "full"}
        As in :func:`build_closed_loop`.
    solver : {"stein", "clarabel", "scs", "cvxopt"}
        ``"stein"``: the exact reduction (module docstring), milliseconds per α. An SDP
        solver: one SDP of (35) per α, then polished.
    solver_options : dict, optional
        Passed to the SDP solver.
    margin : float
        Margin of the (35) re-check, relative to each row (:func:`verify_iss`).
    with_l1 : bool
        Also compute the ℓ1 bound.
    reference_state_bound : float, optional
        The model-following law only (method.md §6b): ``X̄* ≥ max_k ‖x_r*,k‖`` over the
        references the certificate is to cover. Its loop (35) is the error loop
        ``ξ = (e_t, x_i, e_o)`` with ``ε`` as only input (``s̄`` does not enter it), whose
        manifold bounds ``‖e_t‖² ≤ r_e²``; then ``‖x_r‖ ≤ X̄* + r_e`` and the radius reported is
        ``(X̄* + r_e)²`` (``info["error_radius_sq"]`` keeps ``r_e²``).
    progress : callable(message, fraction), optional

    Returns
    -------
    ISSCertificate
        Also when not certified (``feasible``, ``reason`` say why).

    Raises
    ------
    InputError
        Invalid arguments.
    NumericalError
        A numerical method broke down (not a verdict).
    """
    t0 = time.perf_counter()
    if normalisation not in NORMALISATIONS:
        raise InputError(f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}")
    if variant not in VARIANTS:
        raise InputError(f"variant must be one of {VARIANTS}, got {variant!r}")
    if not (np.isfinite(eta) and eta >= 0 and np.isfinite(s_bar) and s_bar >= 0):
        raise InputError(f"η and s̄ must be finite and ≥ 0, got η = {eta!r}, s̄ = {s_bar!r}")
    if workspace_level is not None and not workspace_level > 0:
        raise InputError(f"workspace level c must be > 0, got {workspace_level!r}")
    if not 0 < alpha_tol < 1:
        raise InputError(f"alpha_tol must lie in (0, 1), got {alpha_tol!r}")
    x_star_bound = 0.0
    if design.follows_model:
        x_star_bound = 0.0 if reference_state_bound is None else float(reference_state_bound)
        if not (np.isfinite(x_star_bound) and x_star_bound >= 0):
            raise InputError(f"reference_state_bound must be finite and ≥ 0, got "
                             f"{reference_state_bound!r}")
    elif reference_state_bound is not None:
        raise InputError("reference_state_bound is for the model-following law only")
    s_bar_record = float(s_bar)
    if design.follows_model:
        s_bar = 0.0            # s* does not enter the error loop (method.md §6b)

    def report(msg: str, frac: float) -> None:
        if progress is not None:
            progress(msg, frac)

    report("certify: closed loop (22)-(24)", 0.0)
    loop = build_closed_loop(design, uncertainty=uncertainty)
    rho = spectral_radius(loop.G)
    a_max = 1.0 - rho * rho
    common = dict(variant=variant, normalisation=normalisation, solver=solver, eta=float(eta),
                  s_bar=s_bar_record, spectral_radius_G=rho, alpha_max=a_max,
                  workspace_level=workspace_level, alpha_tol=alpha_tol)
    if not rho < 1.0:
        return _fail(f"the reduced closed loop (22) is unstable: ρ(G) = {rho:.6f} ≥ 1, so no "
                     "α ∈ (0, 1 − ρ(G)²) exists and (35) is infeasible", **common,
                     wall_time_s=time.perf_counter() - t0)
    if variant == "fixed":
        alpha = TOOLBOX_ALPHA
    if alpha is not None and not 0.0 < alpha < a_max:
        return _fail(f"(35) is infeasible at α = {alpha:g}: the feasible α lie in "
                     f"(0, 1 − ρ(G)²) = (0, {a_max:.6g}) (ρ(G) = {rho:.6f})", **common,
                     alpha=float(alpha), wall_time_s=time.perf_counter() - t0)

    T_inv = np.linalg.inv(transformation_T(design))           # exact: entries 0, ±1
    C_x = reduced_state_rows(design)
    C_norm = C_x if normalisation == "tight" else T_inv
    ev = _SteinEvaluator(loop, C_norm, eta, s_bar)
    n_sdp = 0
    info: dict = {}

    # --- choose α (and, for an SDP solver, P) -------------------------------------------
    sdp_P: dict[float, np.ndarray] = {}
    tried: dict[float, float] = {}
    if variant == "fixed":
        best_alpha = TOOLBOX_ALPHA
    elif solver == STEIN:
        report("certify: α search (Stein reduction of (35))", 0.1)
        best_alpha = _search_alpha(lambda a: ev(a).radius_sq, a_max, alpha, alpha_tol, tried)
    else:
        from . import sdp as _sdp
        _sdp.check_solver(solver)
        counter = {"n": 0}

        def sdp_radius(a: float) -> float:
            counter["n"] += 1
            report(f"certify: SDP (35) at α = {a:.5g}", min(0.9, 0.1 + 0.05 * counter["n"]))
            try:
                P_a = _solve_sdp(loop, design, a, eta, s_bar, normalisation, solver,
                                 solver_options)
            except NumericalError:
                return np.inf
            sdp_P[a] = P_a
            try:
                pol = polish(loop, P_a, a, eta, s_bar, Q=_inverse_spd(P_a))
            except NumericalError:
                return np.inf
            k = _kappa(P_a, C_norm)
            return pol.objective / (a * k)

        best_alpha = _search_alpha(sdp_radius, a_max, alpha, alpha_tol, tried)
        n_sdp = counter["n"]
        if best_alpha not in sdp_P:
            return _fail("no SDP of (35) succeeded at any α tried (solver "
                         f"{solver!r}); try solver 'stein'", **common,
                         n_evaluations=n_sdp, wall_time_s=time.perf_counter() - t0)

    # --- build Q = P⁻¹, normalise, choose γ, ω, verify ----------------------------------
    # Candidates α: the best one first, then the other evaluated α by radius (an α where no
    # proof succeeds is an infeasible point of the search, not an error).
    report("certify: multipliers and re-verification", 0.8)
    candidates = _alpha_candidates(best_alpha, tried, a_max,
                                   sdp_P if solver != STEIN and variant != "fixed" else None)
    e2, s2 = float(eta) ** 2, float(s_bar) ** 2
    found: _Attempt | None = None
    first_failed: _Attempt | None = None
    notes: list[str] = []
    log: list[tuple[float, str]] = []
    for a_c in candidates:
        for factor in SLACK_RETRY_FACTORS:
            slack = STRICTNESS_SLACK * factor
            try:
                atts = _attempts_at(design, loop, ev, a_c, slack, variant, solver, sdp_P,
                                    C_norm, C_x, T_inv, eta, s_bar, uncertainty, margin,
                                    NORMALISATION_SLACK * factor, notes)
            except NumericalError as exc:       # Q not positive definite at this α
                notes.append(str(exc))
                atts = []
            ok = [t for t in atts if t.ver.passed(normalisation)]
            if ok:
                found = min(ok, key=lambda t: t.gamma * e2 + t.omega * s2)
                break
            if first_failed is None and atts:
                first_failed = atts[0]
        log.append((float(a_c), "proved" if found is not None else "not proved"))
        if found is not None:
            break
    info["alpha_candidates"] = log
    if notes:
        info["notes"] = notes[:8]
    att = found if found is not None else first_failed
    if att is None:
        return _fail(f"no certificate of (35) could be built at any α tried "
                     f"({', '.join(f'{a:.6g}' for a in candidates)}): {notes[-1] if notes else ''}",
                     **common, n_evaluations=ev.n_eval if solver == STEIN else n_sdp,
                     wall_time_s=time.perf_counter() - t0, info=info)
    ver, P, Q, gamma, omega = att.ver, att.P, att.Q, att.gamma, att.omega
    k_t, k_p, best_alpha, slack = att.kappa_tight, att.kappa_paper, att.alpha, att.slack
    info["proof_form"] = ver.form(normalisation)
    other = "paper" if normalisation == "tight" else "tight"
    info[f"{other}_normalisation_proved"] = ver.passed(other)
    info["slack"] = slack
    info["normalisation_slack"] = att.norm_slack
    info["multipliers"] = att.label
    info["backoff"] = _BACKOFF_TEXT[att.label].format(slack=slack)
    obj = gamma * float(eta) ** 2 + omega * float(s_bar) ** 2
    r_t = _round_up(obj / (best_alpha * k_t))
    r_p = _round_up(obj / (best_alpha * k_p))
    if design.follows_model:
        # ‖x_r‖ ≤ ‖x_r*‖ + ‖e_t‖ ≤ X̄* + r_e (method.md §6b)
        info["error_radius_sq"] = {"tight": r_t, "paper": r_p}
        info["reference_state_bound"] = x_star_bound
        r_t = _round_up((x_star_bound + np.sqrt(r_t)) ** 2)
        r_p = _round_up((x_star_bound + np.sqrt(r_p)) ** 2)
    r_main = r_t if normalisation == "tight" else r_p
    r_paper_opt = None
    if normalisation == "tight" and variant == "optimise":
        evp = _SteinEvaluator(loop, T_inv, eta, s_bar)
        a_p = _search_alpha(lambda a: evp(a).radius_sq, a_max, None, alpha_tol)
        r_paper_opt = evp(a_p).radius_sq
        if design.follows_model:
            r_paper_opt = (x_star_bound + np.sqrt(r_paper_opt)) ** 2
        info["alpha_paper_optimised"] = a_p
    l1 = None
    if with_l1:
        report("certify: ℓ1 impulse-response bound", 0.9)
        try:
            l1 = l1_bound(loop, C_x, eta, s_bar)
            if design.follows_model:
                from dataclasses import replace as _dc_replace

                sup = l1.sup_x_r + x_star_bound
                l1 = _dc_replace(l1, sup_x_r=sup, radius_sq=sup * sup)
        except NumericalError as exc:          # informative only: never blocks (35)
            info["l1_error"] = str(exc)
    pct = None if workspace_level is None else 100.0 * r_main / workspace_level
    cert = ISSCertificate(
        feasible=True, reason="", P=P, Q=Q, alpha=float(best_alpha), gamma=float(gamma),
        omega=float(omega), kappa_tight=float(k_t), kappa_paper=float(k_p), radius_sq=r_main,
        radius_sq_tight=r_t, radius_sq_paper=r_p, radius_sq_paper_optimised=r_paper_opt,
        percent_of_workspace=pct, verification=ver, l1=l1,
        n_evaluations=ev.n_eval if solver == STEIN else n_sdp,
        wall_time_s=time.perf_counter() - t0, info=info, **common)
    reason = _reason(cert)
    report("certify: done", 1.0)
    return _replace(cert, reason=reason)


class _Attempt(NamedTuple):
    """One candidate certificate: stored ``P, Q``, multipliers and their re-check."""

    label: str
    alpha: float
    slack: float
    norm_slack: float
    P: np.ndarray
    Q: np.ndarray
    gamma: float
    omega: float
    kappa_tight: float
    kappa_paper: float
    ver: ISSVerification


#: How each kind of multipliers keeps (35) strict (stored in ``info["backoff"]``).
_BACKOFF_TEXT = {
    "stein": ("Stein multipliers of Q = X_s/ω + X_ε/γ + δ'X_I kept, not polished onto the "
              "boundary of (35): the δ'X_I term is a strict margin (radius raised by at most "
              "{slack:.0e} relative)"),
    "polish": ("polished multipliers for the stored Q, raised by the relative factor "
               "1 + {slack:.0e} (ω, and γ above λ_max(N_εε)); Q keeps its δ'X_I margin"),
    "toolbox": ("toolbox multipliers fixed; Q = X_s/ω + X_ε/γ + δ'X_I with δ' raising the "
                "radius by at most {slack:.0e} relative"),
}


def _alpha_candidates(best: float, tried: dict[float, float], a_max: float,
                      allowed: dict | None) -> list[float]:
    """``best`` first, then the other evaluated α with a finite radius in increasing order of
    radius, at least ``ALPHA_CANDIDATE_SPACING α_max`` apart, at most
    ``ALPHA_PROOF_CANDIDATES`` (``allowed``: only α with a stored SDP point)."""
    order = [best] + sorted((a for a, v in tried.items() if a != best and np.isfinite(v)),
                            key=lambda a: tried[a])
    if allowed is not None:
        order = [a for a in order if a in allowed]
    out: list[float] = []
    for a in order:
        if not out or all(abs(a - b) >= ALPHA_CANDIDATE_SPACING * a_max for b in out):
            out.append(float(a))
        if len(out) >= ALPHA_PROOF_CANDIDATES:
            break
    return out


def _attempts_at(design: LoopDesign, loop: ClosedLoop, ev: _SteinEvaluator, a: float,
                 slack: float, variant: str, solver: str, sdp_P: dict[float, np.ndarray],
                 C_norm: np.ndarray, C_x: np.ndarray, T_inv: np.ndarray, eta: float,
                 s_bar: float, uncertainty: str, margin: float, norm_slack: float,
                 notes: list[str]) -> list[_Attempt]:
    """The candidate certificates at one α and strictness slack, each re-verified.

    ``Q`` is the Stein construction (or the inverse of the SDP's ``P``) normalised so that
    ``λ_max(C Q Cᵀ) = 1/(1 + norm_slack)``. Multipliers: the Stein ones (exact for
    this ``Q`` up to rounding, strict by its ``δ'X_I`` term) and the polished ones (dual form).

    Raises
    ------
    NumericalError
        ``Q`` is not positive definite at this α (the edge of stability).
    """
    lam_C = lambda X, C: float(np.linalg.eigvalsh(C @ X @ C.T)[-1])  # noqa: E731
    cands: list[tuple[str, float, float]] = []
    if variant == "fixed":
        pt = ev(a)
        Q = (TOOLBOX_OMEGA ** -1) * pt.X_s + (TOOLBOX_GAMMA ** -1) * pt.X_e
        X_I = _stein(loop.G / np.sqrt(1.0 - a), np.eye(Q.shape[0]))
        Q = Q + slack * lam_C(Q, C_norm) / max(lam_C(X_I, C_norm), 1e-300) * X_I
        Q = 0.5 * (Q + Q.T)
        P = _inverse_spd(Q)
        cands.append(("toolbox", TOOLBOX_GAMMA, TOOLBOX_OMEGA))
    else:
        if solver == STEIN:
            Q, g0, w0 = _q_matrix(ev, ev(a), slack)
        else:
            Q = _inverse_spd(sdp_P[a])
        # normalise: λ_max(C Q Cᵀ) = 1/(1 + slack_n), i.e. T'PT ≻ N with P = Q⁻¹; the
        # scale s maps Q → Q/s, P → sP, (γ, ω) → (sγ, sω)
        s = lam_C(Q, C_norm) * (1.0 + norm_slack)
        Q = Q / s
        Q = 0.5 * (Q + Q.T)
        P = _inverse_spd(Q)
        if solver == STEIN:
            cands.append(("stein", g0 * s, w0 * s))
        try:
            pol = polish(loop, P, a, eta, s_bar, slack=slack, Q=Q)
            cands.append(("polish", pol.gamma, pol.omega))
        except NumericalError as exc:
            notes.append(str(exc))
    k_t = (1.0 - norm_slack) / lam_C(Q, C_x)
    k_p = (1.0 - norm_slack) / lam_C(Q, T_inv)
    if variant == "optimise":
        if C_norm is C_x:
            k_t = 1.0
        else:
            k_p = 1.0
    out = []
    for label, g, w in cands:
        ver = verify_iss(design, P, a, g, w, k_t, k_p, Q=Q, uncertainty=uncertainty,
                         margin_rel=margin)
        out.append(_Attempt(label, float(a), slack, norm_slack, P, Q, float(g), float(w),
                            k_t, k_p, ver))
    return out


def _replace(cert: ISSCertificate, **kw) -> ISSCertificate:
    from dataclasses import replace
    return replace(cert, **kw)


def _reason(cert: ISSCertificate) -> str:
    if cert.certified:
        return ""
    v = cert.verification
    if v is not None and not v.passed(cert.normalisation):
        lam_d = v.dual_lmi.eigenvalue.lambda_max if v.dual_lmi is not None else float("nan")
        return (f"(35) or the {cert.normalisation} normalisation failed its re-check at α = "
                f"{cert.alpha:.6g}: λ_max (row-scaled) = {v.lmi.eigenvalue.lambda_max:.3e} "
                f"from P, {lam_d:.3e} in the dual form, margin required {v.margin:.1e}; "
                f"proof: {v.proof}")
    if cert.workspace_level is None:
        return "no workspace level c given: the manifold cannot be compared with the workspace"
    return (f"the invariant manifold (41) is larger than the workspace: ‖x_r‖² ≤ "
            f"{cert.radius_sq:.4g} = {cert.percent_of_workspace:.1f} % of c = "
            f"{cert.workspace_level:.4g} ({cert.normalisation} normalisation)")


def _round_up(x: float) -> float:
    """Move a computed positive bound a few ulps up (it is a quotient of computed values)."""
    for _ in range(4):
        x = float(np.nextafter(x, np.inf))
    return x


def _kappa(P: np.ndarray, C: np.ndarray) -> float:
    """``1/λ_max(C P⁻¹ Cᵀ)``: the largest κ with ``TᵀPT ⪰ κ N`` (C = C_x or T⁻¹)."""
    Y = sla.cho_solve(sla.cho_factor(P), C.T)
    M = C @ Y
    return 1.0 / float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1])


def _search_alpha(radius: Callable[[float], float], a_max: float, alpha: float | None,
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


def _solve_sdp(loop: ClosedLoop, design: LoopDesign, alpha: float, eta: float, s_bar: float,
               normalisation: str, solver: str, solver_options: dict | None) -> np.ndarray:
    """One SDP of (35) at fixed α: minimise ``γη² + ωs̄²`` with the normalisation.

    Returns the (symmetrised) ``P``; an inaccurate solver status still returns its point
    when it has one (the polish and the re-check decide whether it is a certificate).
    """
    import cvxpy as cp

    from . import sdp as _sdp

    G, Bt, Et = loop.G, loop.B_tilde, loop.E_tilde
    n, ms, ne = G.shape[0], Bt.shape[1], Et.shape[1]
    Theta = np.hstack([G, Bt, Et])
    P = cp.Variable((n, n), symmetric=True, name="P")
    gamma = cp.Variable(name="gamma", nonneg=True)
    omega = cp.Variable(name="omega", nonneg=True)
    D = cp.bmat([[(1.0 - alpha) * P, np.zeros((n, ms)), np.zeros((n, ne))],
                 [np.zeros((ms, n)), omega * np.eye(ms), np.zeros((ms, ne))],
                 [np.zeros((ne, n)), np.zeros((ne, ms)), gamma * np.eye(ne)]])
    M = _sdp.symmetric_block([[Theta.T @ P @ Theta - D]], [n + ms + ne])
    T = transformation_T(design)
    Nm = np.eye(n)
    if normalisation == "tight":
        Nm = np.zeros((n, n))
        Nm[:design.r, :design.r] = np.eye(design.r)
    TPT = _sdp.symmetric_block([[T.T @ P @ T]], [n])
    e2, s2 = float(eta) ** 2, float(s_bar) ** 2
    obj = (e2 if e2 > 0 else 1e-9) * gamma + (s2 if s2 > 0 else 1e-9) * omega
    scale = max(1.0, float(np.abs(Theta).max()) ** 2)
    prob = cp.Problem(cp.Minimize(obj), [_sdp.negative_definite(M, 1e-7 * scale),
                                         cp.PSD(TPT - Nm)])
    try:
        _sdp.solve(prob, solver, options=solver_options, what=f"(35) at α = {alpha:.5g}")
    except _sdp.InaccurateSolveError:
        if P.value is None:
            raise
    except _sdp.InfeasibleLMIError as exc:
        raise NumericalError(str(exc)) from exc
    return _sdp.symmetric_value(P)


# ----------------------------------------------------------------------------------------
# Convenience: a LoopDesign from the stage designs, and the overall verdict
# ----------------------------------------------------------------------------------------
def loop_design(model, observer, controller, reference) -> LoopDesign:
    """Assemble a :class:`LoopDesign` from the designs of stages ``synth-observer`` and
    ``synth-controller``.

    Parameters
    ----------
    model : ReducedModel
    observer : ObserverDesign
    controller : ControllerDesign
    reference : ReferenceModel

    Returns
    -------
    LoopDesign
    """
    return LoopDesign(
        reduced=model, A_o=observer.A_o, B_o=observer.B_o, C_o=observer.C_o, K_o=observer.K_o,
        q_d=observer.q_d, A_s=reference.A_s, B_s=reference.B_s, C_s=reference.C_s,
        L=controller.L, L_star=controller.L_star, L_i=controller.L_i,
        feedforward=controller.feedforward, alpha_o=observer.alpha_o,
        alpha_c=controller.alpha_c, reference_kind=reference.kind)


@dataclass(frozen=True)
class Verdict:
    """The overall verdict of stage ``certify`` (issue 6).

    Attributes
    ----------
    level : {"robot", "design-model", "none"}
        ``"robot"``: ISS certificate proved and inside the workspace, both full-order spectral
        radii below 1 and η measured on the accurate plant. ``"design-model"``: certified on
        the design model only. ``"none"``: not certified.
    certified_for_robot : bool
    reasons : tuple of str
        Every reason that lowered the level.
    """

    level: str
    certified_for_robot: bool
    reasons: tuple[str, ...]


def verdict(iss: ISSCertificate, design_model_radius: float | None,
            accurate_radius: float | None, eta_on_accurate_plant: bool,
            other_models: dict[str, float] | None = None) -> Verdict:
    """Combine the ISS certificate and the full-order spectral radii (issue 6).

    Parameters
    ----------
    iss : ISSCertificate
    design_model_radius : float or None
        Full-order spectral radius of the loop on the backward-Euler design model
        (``None``: not computed, which is a reason to fail).
    accurate_radius : float or None
        The same on the accurate sampled-data plant.
    eta_on_accurate_plant : bool
        Whether η was measured on the accurate plant (stage ``bound``).
    other_models : dict name → spectral radius, optional
        The same loop on other models of the robot (a refined mesh, another material): an
        unstable one withdraws "certified for the robot".

    Returns
    -------
    Verdict
    """
    hard: list[str] = []
    if not iss.certified:
        hard.append(iss.reason or "ISS certificate not established")
    if design_model_radius is None:
        hard.append("the full-order spectral radius on the design model was not computed")
    elif not design_model_radius < 1.0:
        hard.append(f"the full-order loop on the design model is unstable: spectral radius "
                    f"{design_model_radius:.6f} ≥ 1, whatever the LMIs said")
    soft: list[str] = []
    if accurate_radius is None:
        soft.append("the sampled-data loop on the accurate plant was not computed")
    elif not accurate_radius < 1.0:
        soft.append(f"the sampled-data loop on the accurate plant is unstable: spectral radius "
                    f"{accurate_radius:.6f} ≥ 1 (spillover of modes the design model damps, "
                    "method.md §8)")
    if not eta_on_accurate_plant:
        soft.append("η was not measured on the accurate plant")
    for name, rho in (other_models or {}).items():
        if not rho < 1.0:
            soft.append(f"the loop is unstable on the other model {name!r} of the robot: spectral "
                        f"radius {rho:.6f} ≥ 1 (the gains rely on what this model gets wrong)")
    if hard:  # every reason is reported, the robot's too
        return Verdict("none", False, tuple(hard) + tuple(soft))
    if soft:
        return Verdict("design-model", False,
                       ("certified on the design model only",) + tuple(soft))
    return Verdict("robot", True, ())
