"""Stage ``certify``: ISS of the whole loop and the invariant manifold (method.md §7, §9).

ISS (34)–(35) of the closed loop (22)–(24) (:mod:`~softtrack_cli.lmi.closed_loop`):
``P ≻ 0``, ``α ∈ (0, 1)``, ``γ, ω > 0`` with ``W = [B̃, Ẽ]``, ``Θ = [G, W]`` ::

    Θᵀ P Θ − diag((1−α) P, ω I, γ I) ≺ 0                                              (35)

then ``ξᵀPξ`` enters and stays below ``(γη² + ω‖s*‖²)/α`` (36), and with ``T`` of (37)
(``ζ = (x_r, x_r*, x_i, e_o) ↦ ξ``, ``ξ = T ζ``) the reduced state obeys (41)
``‖x_r‖² ≤ (γη² + ωs̄²) / (κ α)`` where ``TᵀPT ⪰ κ N``: ``N = I`` is the paper's
normalisation (``κ = λ_min(TᵀPT)``), ``N = diag(I_r, 0)`` the tight one (method.md §7).

This module builds the certificate (:func:`certify_iss`) and the stage's overall
:func:`verdict`. The parts it is made of live beside it:

- :mod:`~softtrack_cli.lmi.stein`: the exact reduction of (35) to two Stein equations, and
  the search over α (milliseconds per α, not an SDP). The SDP of (35) itself is still offered
  (``solver="clarabel" | "scs" | "cvxopt"``: one SDP per α of the golden-section search); the
  tests check it against the reduction;
- :mod:`~softtrack_cli.lmi.polish`: for fixed ``P``, the smallest ``γη² + ωs̄²``, which turns
  any near-feasible ``P`` into a certificate;
- :mod:`~softtrack_cli.lmi.iss_verify`: (35) and the normalisations rebuilt from the stored
  values and proved (primal form in ``P``, dual form in ``Q = P⁻¹``);
- :mod:`~softtrack_cli.lmi.l1_bound`: the ℓ1 impulse-response bound for a start at rest.

Whatever the source of ``P`` (the Stein construction or an SDP point), the certificate is made
by the same two steps: the multipliers, then the re-verification. **Back-off**: a polished
point sits on the boundary of (35) up to its relative slack, which rounding can eat; so the
Stein multipliers of ``Q = X_s/ω + X_ε/γ + δ'X_I`` (strict by ``δ'X_I``) are kept as a second
candidate, both are re-verified, and the proved one with the smaller ``γη² + ωs̄²`` is kept
(``info["multipliers"]``, ``info["backoff"]``). If neither is proved, the slacks grow
(:data:`SLACK_RETRY_FACTORS`), then the next best α of the search is tried (an α where no
proof succeeds is an infeasible point, ``info["alpha_candidates"]``). The certificate says
which form carried the proof (``info["proof_form"]``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np
import scipy.linalg as sla

from ..errors import InputError, NumericalError
from .closed_loop import (ClosedLoop, build_closed_loop, reduced_state_rows, spectral_radius,
                          transformation_T)
from .iss_verify import NORMALISATIONS, VERIFY_MARGIN_REL, ISSVerification, verify_iss
from .l1_bound import L1Bound, l1_bound
from .loop import LoopDesign
from .polish import STRICTNESS_SLACK, polish
from .stein import ALPHA_TOL, SteinEvaluator, search_alpha, stein_q_matrix, stein_solve

# ----------------------------------------------------------------------------------------
# Tolerances, each with its reason
# ----------------------------------------------------------------------------------------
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
#: The authors' toolbox certificate (``tracking_stability.m``): fixed α, ω, γ, feasibility
#: only (method.md §6).
TOOLBOX_ALPHA, TOOLBOX_OMEGA, TOOLBOX_GAMMA = 0.05, 1.0, 7.0

VARIANTS = ("optimise", "fixed")
STEIN = "stein"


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
        ``"stein"``: the exact reduction (:mod:`~softtrack_cli.lmi.stein`), milliseconds per
        α. An SDP solver: one SDP of (35) per α, then polished.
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
    ev = SteinEvaluator(loop, C_norm, eta, s_bar)
    n_sdp = 0
    info: dict = {}

    # --- choose α (and, for an SDP solver, P) -------------------------------------------
    sdp_P: dict[float, np.ndarray] = {}
    tried: dict[float, float] = {}
    if variant == "fixed":
        best_alpha = TOOLBOX_ALPHA
    elif solver == STEIN:
        report("certify: α search (Stein reduction of (35))", 0.1)
        best_alpha = search_alpha(lambda a: ev(a).radius_sq, a_max, alpha, alpha_tol, tried)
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

        best_alpha = search_alpha(sdp_radius, a_max, alpha, alpha_tol, tried)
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
        evp = SteinEvaluator(loop, T_inv, eta, s_bar)
        a_p = search_alpha(lambda a: evp(a).radius_sq, a_max, None, alpha_tol)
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


def _attempts_at(design: LoopDesign, loop: ClosedLoop, ev: SteinEvaluator, a: float,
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
        X_I = stein_solve(loop.G / np.sqrt(1.0 - a), np.eye(Q.shape[0]))
        Q = Q + slack * lam_C(Q, C_norm) / max(lam_C(X_I, C_norm), 1e-300) * X_I
        Q = 0.5 * (Q + Q.T)
        P = _inverse_spd(Q)
        cands.append(("toolbox", TOOLBOX_GAMMA, TOOLBOX_OMEGA))
    else:
        if solver == STEIN:
            Q, g0, w0 = stein_q_matrix(ev, ev(a), slack)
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


def _inverse_spd(Q: np.ndarray) -> np.ndarray:
    try:
        c = sla.cho_factor(Q)
    except np.linalg.LinAlgError as exc:
        raise NumericalError(f"certify: the Stein solution Q is not positive definite ({exc}); "
                             "the loop is at the edge of stability") from exc
    P = sla.cho_solve(c, np.eye(Q.shape[0]))
    return 0.5 * (P + P.T)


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
# The overall verdict
# ----------------------------------------------------------------------------------------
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
