"""(35) rebuilt from a certificate's stored values and re-verified (method.md §7, §9).

ISS (34)–(35): ``P ≻ 0``, ``α ∈ (0, 1)``, ``γ, ω > 0`` with ``W = [B̃, Ẽ]``, ``Θ = [G, W]`` ::

    Θᵀ P Θ − diag((1−α) P, ω I, γ I) ≺ 0                                              (35)

and the normalisations ``TᵀPT ⪰ κ N`` of (41) (``N = I`` the paper's, ``N = diag(I_r, 0)``
the tight one).

**Re-verification** (method.md §9): (35) assembled again from the stored ``P, α, γ, ω``
and the stored gains with rounding-error radii (:class:`~softtrack_cli.lmi.verify.Bounded`),
proved ``≺ −margin·I`` by Rump's Cholesky criterion and checked by eigenvalues; the
normalisations ``TᵀPT − κN ≻ 0`` proved the same way. The equivalent dual form in the
stored ``Q = P⁻¹`` (:func:`dual_lmi35_matrix`, ``κ CQCᵀ ≺ I``, ``Q ≻ 0``) is checked as
well: when the optimal α sits near ``1 − ρ(G)²`` (a slow mode of ``G`` that ε and s* do not
excite), ``P`` is ill-conditioned (cond 3e6 on the trunk at r = 16), the entries of
``ΘᵀPΘ`` and ``(1−α)P`` cancel, and the rounding radius of (35) from ``P`` exceeds its
margin, while the dual form has no such cancellation. :attr:`ISSVerification.proof` says
which form carried the proof.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import InputError
# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import VERIFY_MARGIN_REL
from .closed_loop import bounded_blocks, closed_loop_bounded, reduced_state_rows, transformation_T
from .loop import LoopDesign
from .verify import Bounded, LMICheck, check_lmi, one_minus


NORMALISATIONS = ("tight", "paper")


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
    G, Bt, Et = closed_loop_bounded(design, uncertainty)
    Theta = bounded_blocks([[G, Bt, Et]])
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
    G, Bt, Et = closed_loop_bounded(design, uncertainty)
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
