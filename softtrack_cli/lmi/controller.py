"""Stage ``synth-controller``: PI-like tracking control designed by LMI (method.md §6).

The loop (21) with ``z = (e_t, x_r*, x_i)``, the control law (20) ``u = −L* x_r* − L x̂_r −
d̂_u − L_i x_i`` (``K_c = [L, L + L*, L_i]``), the LMI (33') with the decay rate ``α_c``, the
effort penalty ``ρ_u`` and the gain bound ``[[−κ_c X_t, (R Y)ᵀ], [R Y, −I]] ≺ 0`` (``X_t ⪰ I``,
``Y = K_c X_t``, ``μ = 1/α_t``) are written out in :mod:`~softtrack_cli.lmi.controller_lmi`,
which assembles their matrices. This module solves them: the checks before any LMI, the
problem posed to the solver, its margins and retries, and the design it returns.

Objective and normalisation. (33') and the gain bound written with a free level ``t``,
``[[−κ_c X_t, (R Y)ᵀ], [R Y, −t I]] ≺ 0`` with ``X_t ⪰ t I`` (which still gives
``‖B_r K_c‖₂ < √κ_c``), are invariant under the congruence ``(X_t, Y, t, β_t, γ_t, ω_t, μ) →
(sX_t, sY, st, β_t/s, γ_t/s, ω_t/s, sμ)``: only the products ``μβ_t, μγ_t, μω_t`` mean
something (the squared ℓ2 gains from ``w``, ``ε`` and ``s*`` to the tracking error, the paper's
stated aim). The design therefore fixes ``μ = μ₀ = ‖C̃‖₂²`` (any value gives the same gains
``K_c``; this one makes ``t`` of order 1) and minimises ``c_β β_t + c_γ γ_t + c_ω ω_t``, i.e. the
weighted sum of the three squared gains; the solution is then rescaled to ``t = 1`` (``X_t ⪰ I``,
the stored normalisation). ``c_μ`` only multiplies that objective and does not change the
optimum. Why not the former ``X_t ⪰ I`` with ``μ`` free and ``β_t + γ_t + ω_t + μ`` minimised: the
normalisation forces ``μ ≥ ‖C̃ X_t C̃ᵀ‖ ≳ ‖C̃‖²`` (2·10³ on the beam, whose scaled saddle row of
``C_t`` has norm 46), while ``β_t, γ_t, ω_t ≈ 10⁻²``: the objective is μ to a relative 10⁻⁵, below the
solver's tolerance, and Clarabel and SCS ended "optimal inaccurate".

Two more reformulations, both exact or stated:

- The input blocks ``−β_t I, −ω_t I, −γ_t I`` are eliminated by a Schur complement that keeps
  the margin: ``M ⪯ −δ I`` holds iff ``b_β = 1/(β_t − δ) > 0`` (same for ω, γ) and

      [[ −(1−α_c) X_t , *                                     , *    ],
       [ A_c X_t − B̄ Y , −X_t + b_β B̄B̄ᵀ + b_ω B_sB_sᵀ + b_γ B_εB_εᵀ , *    ],
       [ C̃ X_t        , 0                                     , −μ I ]]  ⪯ −δ I   (33'')

  (plus the ``ρ_u Y`` rows), linear in ``(X_t, Y, b)``, with ``β_t = δ + 1/b_β`` convex in ``b_β``.
  It is ``m + m_s + n_ε`` rows smaller (86 → 68 on the trunk).
- Margins at the level t. The congruence above scales the blocks of (33') unevenly: the
  ``X_t`` and ``μ`` rows by ``s``, the input rows by ``1/s``. (33') ⪯ −δI and the gain bound
  ⪯ −δI at the stored normalisation ``X_t ⪰ I`` are therefore exactly (33'') ⪯ −δ t I with
  ``b_k = 1/(β_k − δ/t)`` and the gain bound ⪯ −δ t I at the level ``t``, and the objective
  ``Σ c_k β_k = Σ c_k (1/b_k + δ/t)`` (convex). After rescaling to ``t = 1`` every block has
  the margin ``δ`` whatever ``t`` the solver returns, so one solve suffices (a margin fixed
  at ``δ`` became ``δ min(t, 1/t)`` after the rescaling and needed a second solve at ``μ₀/t``
  whenever ``t`` was far from 1: 2 × 100 s on the trunk at r = 16 with Clarabel).
- The optimum is not attained: the objective keeps falling as ``X_t`` grows in some
  directions (Clarabel crept on for 50+ iterations at 10⁻⁹ residuals on the trunk). The
  condition number of ``X_t`` is bounded, ``X_t ⪯ x̄ t I`` (:data:`CONDITION_BOUND`). The bound
  is active at the optimum (an interior-point solver that reaches the optimum, CVXOPT, ends
  at cond X_t = x̄), so x̄ is a design choice; it keeps ``V = zᵀX_t⁻¹z`` well inside float64
  for the re-check.

The full (33') is re-assembled from the stored ``X_t, K_c, β_t, γ_t, ω_t, μ`` and re-checked
(:func:`verify_controller`), so nothing above is taken on trust.

The paper's literal block-diagonal variant (33) (``structure="block-diagonal"``) is offered
too; it is infeasible whenever the integrator is present
(:func:`~softtrack_cli.lmi.controller_lmi.integrator_witness`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import (
    CONTROLLER_DECAY_RATE as DECAY_RATE,
    CONTROLLER_GAIN_BOUND as GAIN_BOUND,
    CONTROLLER_LMI_MARGIN as LMI_MARGIN,
    CONDITION_BOUND,
)
from ..errors import DesignImpossibleError, InputError, NumericalError
from ..reduction.types import ReducedModel
from . import sdp
from .controller_lmi import (
    LoopMatrices,
    controller_gain_bound_matrix,
    controller_lmi_matrix,
    error_loop_matrices,
    input_basis,
    literal_lmi_matrix,
    loop_matrices,
)
from .reference import ReferenceModel
from .verify import LMICheck, check_lmi

#: Margins tried in turn, as multiples of the margin asked for, when a solution fails its
#: float64 re-check: the solver meets a margin only to its own (relative) tolerance, which on
#: a badly scaled LMI (entries of X_t up to 1e3) can exceed 1e-6.
MARGIN_RETRY_FACTORS = (1.0, 10.0, 100.0)
#: Default objective weights of (33') (module docstring for why all 1).
OBJECTIVE_WEIGHTS: dict[str, float] = {"beta": 1.0, "gamma": 1.0, "omega": 1.0, "mu": 1.0}
#: β_t of the literal (33), fixed so that its ``−β_t diag(X_1, I)`` block is linear (the
#: authors' toolbox value).
LITERAL_BETA = 20.0
#: Smallest acceptable σ_min/σ_max of [[A_r − I, B_r], [C_t, 0]] (integral action, judged by
#: conditioning) and of the PBH matrix [A_r − λI, B_r] (stabilisability).
RANK_RCOND_TOL = 1e-8


@dataclass(frozen=True)
class ControllerDesign:
    """A tracking controller (20) and the evidence behind it.

    Attributes
    ----------
    K_c : (m, 2r + p_t) float
        ``[L, L + L*, L_i]``, N per state unit.
    L, L_star, L_i : arrays
        ``L`` (m, r), ``L*`` (m, r), ``L_i`` (m, p_t).
    X_t : (n_z, n_z) float
        ``X_t = P_t⁻¹``, exactly symmetric.
    beta_t, gamma_t, omega_t, mu : float
        ISS gains of (33') (``mu = 1/α_t``); ``beta_t`` is the fixed value for the literal (33).
    alpha_c : float
        Decay rate: ``ρ(A_c − B̄K_c) < √(1 − α_c)``.
    kappa_c : float
        Gain-bound constant: ``(R K_c) X_t (R K_c)ᵀ ≺ κ_c I`` with ``X_t ⪰ I``, hence
        ``‖B_r K_c‖₂ = ‖R K_c‖₂ < √κ_c``.
    rho_u : float
        Effort penalty (0: none).
    u_basis : (m, m) float
        ``R`` of ``B_r = Q R`` (input coordinates in which ``B_r`` is orthonormal).
    spectral_radius : float
        ``ρ(A_c − B̄ K_c)``.
    loop : LoopMatrices
    feedforward : (m, m_s) float or None
        ``N`` of ``u_ff = N s*`` when enabled.
    structure : str
        ``"full"`` (33') or ``"block-diagonal"`` (the paper's (33)).
    uncertainty : str
        ``"complement"`` or ``"full"``.
    weights : dict
        Objective weights used.
    margin : float
        Strict margin δ of the LMIs actually used (the one asked for, or a larger one of
        :data:`MARGIN_RETRY_FACTORS` when the solution at the smaller one failed its re-check).
    verify_margin : float
        Margin required of the re-checks, δ/2.
    lmi_check, gain_check : LMICheck
        Re-checks of (33') (or (33)) and of the gain bound, from ``X_t`` and ``K_c``.
    integral_rcond : float
        σ_min/σ_max of ``[[A_r − I, B_r], [C_t, 0]]``.
    solver, status : str
    solve_time_s : float, s
    """

    K_c: np.ndarray
    L: np.ndarray
    L_star: np.ndarray
    L_i: np.ndarray
    X_t: np.ndarray
    beta_t: float
    gamma_t: float
    omega_t: float
    mu: float
    alpha_c: float
    kappa_c: float
    rho_u: float
    u_basis: np.ndarray
    spectral_radius: float
    loop: LoopMatrices
    feedforward: np.ndarray | None
    structure: str
    uncertainty: str
    weights: dict
    margin: float
    verify_margin: float
    lmi_check: LMICheck
    gain_check: LMICheck
    integral_rcond: float
    solver: str
    status: str
    solve_time_s: float
    info: dict = field(default_factory=dict)

    @property
    def verified(self) -> bool:
        """Both LMIs passed both re-checks and the spectral radius meets the decay rate."""
        return (self.lmi_check.passed and self.gain_check.passed
                and self.spectral_radius < np.sqrt(1.0 - self.alpha_c))


# ----------------------------------------------------------------------------------------
# Checks before any LMI
# ----------------------------------------------------------------------------------------
def check_integral_action(A_r: np.ndarray, B_r: np.ndarray, C_t: np.ndarray, *,
                          rcond_tol: float = RANK_RCOND_TOL) -> float:
    """The integral action is stabilisable iff ``rank [[A_r − I, B_r], [C_t, 0]] = r + p_t``.

    Judged by conditioning: ``σ_min/σ_max ≥ rcond_tol`` (method.md §6). Needs ``p_t ≤ m``.

    Returns
    -------
    float
        The ratio σ_min/σ_max (of the r + p_t rows).

    Raises
    ------
    DesignImpossibleError
        ``p_t > m``, or the matrix is (nearly) rank deficient.
    """
    r, m = B_r.shape
    p_t = C_t.shape[0]
    if p_t > m:
        raise DesignImpossibleError(
            f"integral action on p_t = {p_t} tracked outputs needs at least as many inputs, "
            f"but m = {m}: track at most {m} outputs (method.md §6)")
    Mx = np.block([[A_r - np.eye(r), B_r], [C_t, np.zeros((p_t, m))]])
    s = np.linalg.svd(Mx, compute_uv=False)
    rc = float(s[r + p_t - 1] / s[0]) if s[0] > 0 else 0.0
    if rc < rcond_tol:
        raise DesignImpossibleError(
            f"integral action not stabilisable: [[A_r − I, B_r], [C_t, 0]] has σ_{r + p_t}/σ_1 "
            f"= {rc:.2e} < {rcond_tol:g}, so its rank is below r + p_t = {r + p_t}: some "
            "combination of the tracked outputs cannot be held at a constant reference by the "
            "inputs (the DC gain C_t (I − A_r)⁻¹ B_r has no full row rank); track fewer or "
            "other outputs")
    return rc


def check_stabilisability(A_r: np.ndarray, B_r: np.ndarray, ref: ReferenceModel | None,
                          alpha_c: float, *, rcond_tol: float = RANK_RCOND_TOL) -> None:
    """What ``ρ(A_c − B̄K_c) < √(1 − α_c)`` needs of the plant and of the reference model.

    - The reference model's modes are not affected by the controller (the ``x_r*`` block of
      (21) has no input): ``ρ(A_r*)² < 1 − α_c`` (``ref=None``: the model-following loop, whose
      reference generator is outside the loop).
    - Every mode ``λ`` of ``A_r`` with ``|λ| ≥ √(1 − α_c)`` must be controllable (PBH on
      ``[A_r − λI, B_r]`` by conditioning).

    Raises
    ------
    DesignImpossibleError
    """
    thr = float(np.sqrt(1.0 - alpha_c))
    rho_s = 0.0 if ref is None else float(np.max(np.abs(np.linalg.eigvals(ref.A_s))))
    if rho_s >= thr:
        raise DesignImpossibleError(
            f"the decay rate α_c = {alpha_c:g} asks ρ < {thr:.5f}, but the reference model "
            f"({ref.kind}) has spectral radius {rho_s:.5f}, and the controller cannot move its "
            f"modes: use α_c < 1 − ρ(A_r*)² = {1 - rho_s ** 2:.4g} or a faster reference model")
    r = A_r.shape[0]
    Bs = B_r / max(np.linalg.norm(B_r, 2), 1e-300)
    for lam in np.linalg.eigvals(A_r):
        if abs(lam) < thr or lam.imag < 0:
            continue
        s = np.linalg.svd(np.hstack([A_r - lam * np.eye(r), Bs]), compute_uv=False)
        if s[-1] / s[0] < rcond_tol:
            raise DesignImpossibleError(
                f"the mode λ = {lam:.6g} (|λ| = {abs(lam):.5f}) of the reduced model is "
                f"uncontrollable (PBH σ_min/σ_max = {s[-1] / s[0]:.2e}) and slower than the "
                f"decay rate α_c = {alpha_c:g} allows: lower α_c or add actuation")



# ----------------------------------------------------------------------------------------
# Design
# ----------------------------------------------------------------------------------------
def _feedforward(B_r: np.ndarray, ref: ReferenceModel) -> np.ndarray:
    if ref.kind == "plant":
        return np.eye(B_r.shape[1])
    return np.linalg.lstsq(B_r, ref.B_s, rcond=None)[0]


def design_controller(
    model: ReducedModel,
    reference: ReferenceModel,
    *,
    alpha_c: float = DECAY_RATE,
    kappa_c: float = GAIN_BOUND,
    rho_u: float = 0.0,
    uncertainty: str = "complement",
    weights: dict[str, float] | None = None,
    structure: str = "full",
    feedforward: bool = False,
    q_d: int = 0,
    literal_beta: float = LITERAL_BETA,
    margin: float = LMI_MARGIN,
    condition_bound: float = CONDITION_BOUND,
    solver: str = sdp.DEFAULT_SOLVER,
    solver_options: dict | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> ControllerDesign:
    """Design the tracking controller by LMI (33') (or the paper's (33)), method.md §6.

    Parameters
    ----------
    model : ReducedModel
        Uses ``A`` (r, r), ``B`` (r, m), ``C_t`` (p_t, r).
    reference : ReferenceModel
        (9), with r states and p_t outputs.
    alpha_c : float in [0, 1)
        Decay rate.
    kappa_c : float, > 0
        Gain-bound constant.
    rho_u : float, ≥ 0
        Effort penalty (rows ``ρ_u Y`` beside ``C̃ X_t``); 0 disables it.
    uncertainty : {"complement", "full"}
        ``B_ε = [B_r⊥; 0; 0]`` (the paper's) or the identity input of the whole residual.
    weights : dict, optional
        Objective weights ``{"beta", "gamma", "omega", "mu"}`` (missing keys take
        :data:`OBJECTIVE_WEIGHTS`), each ≥ 0.
    structure : {"full", "block-diagonal"}
        (33') with a full ``X_t`` (default), or the paper's literal (33).
    feedforward : bool
        Add ``u_ff = N s*``, ``N = B_r⁺ B_r*`` (``I`` for the plant reference); default off.
    q_d : int
        The observer's disturbance order (the literal (33) only).
    literal_beta : float
        Fixed β_t of the literal (33).
    margin : float, > 0
    condition_bound : float, > 1
        x̄ of ``I ⪯ X_t ⪯ x̄ I`` (structure "full"; :data:`CONDITION_BOUND` for why).
    solver : {"auto", "clarabel", "scs", "cvxopt"}
        ``"auto"`` picks by the LMI's size (:func:`~softtrack_cli.lmi.sdp.pick_solver`).
    solver_options : dict, optional
    progress : callable(message, fraction), optional

    Returns
    -------
    ControllerDesign

    Raises
    ------
    DesignImpossibleError
        Integral action not stabilisable, a reference model too slow for α_c, an
        uncontrollable slow mode, or an infeasible LMI (always for the literal (33) with
        the integrator).
    NumericalError
        A solver status other than optimal / infeasible, or a failed re-check.
    """
    A_r, B_r, C_t = (np.asarray(model.A, float), np.asarray(model.B, float),
                     np.asarray(model.C_t, float))
    r, m = B_r.shape
    if not 0.0 <= alpha_c < 1.0:
        raise InputError(f"decay rate α_c must lie in [0, 1), got {alpha_c}")
    if not condition_bound > 1:
        raise InputError(f"condition_bound must be > 1, got {condition_bound}")
    if kappa_c <= 0 or margin <= 0 or rho_u < 0:
        raise InputError("kappa_c and margin must be > 0 and rho_u ≥ 0")
    if structure not in ("full", "block-diagonal"):
        raise InputError(f"structure must be 'full' or 'block-diagonal', got {structure!r}")
    w = dict(OBJECTIVE_WEIGHTS)
    for key, val in (weights or {}).items():
        if key not in w:
            raise InputError(f"unknown objective weight {key!r}; use {sorted(w)}")
        if not val >= 0:
            raise InputError(f"objective weight {key!r} must be ≥ 0, got {val}")
        w[key] = float(val)
    if structure == "block-diagonal" and rho_u > 0:
        raise InputError("the effort penalty rho_u is offered with structure 'full' only")

    def report(msg: str, frac: float) -> None:
        if progress is not None:
            progress(msg, frac)

    follows = reference.follows_model
    if follows and structure != "full":
        raise InputError("the model-following law is designed with structure 'full' (33') only")
    report("controller: integral action and stabilisability", 0.0)
    rc = check_integral_action(A_r, B_r, C_t)
    if follows:
        # the reference generator is outside the feedback loop: only the plant's slow modes
        check_stabilisability(A_r, B_r, None, alpha_c)
        N_ff = np.eye(m)
        loop = error_loop_matrices(A_r, B_r, C_t, uncertainty=uncertainty, q_d=q_d)
        w["omega"] = 0.0
    else:
        check_stabilisability(A_r, B_r, reference, alpha_c)
        N_ff = _feedforward(B_r, reference) if feedforward else None
        loop = loop_matrices(A_r, B_r, C_t, reference, uncertainty=uncertainty,
                             feedforward=N_ff, q_d=q_d)
    R_u = input_basis(B_r)

    import cvxpy as cp

    name = "(33')" if structure == "full" else "(33), block-diagonal X_t"
    delta = cp.Parameter(nonneg=True, name="margin")
    if structure == "full":
        mu0 = max(float(np.linalg.norm(loop.C_tilde, 2)) ** 2, 1.0)
        build = lambda mu_design: _full_problem(cp, loop, R_u, alpha_c, kappa_c, rho_u, w,  # noqa: E731
                                                delta, mu_design, condition_bound)
    else:
        mu0 = None
        build = lambda mu_design: _literal_problem(cp, loop, R_u, alpha_c, kappa_c, w,  # noqa: E731
                                                   delta, literal_beta)
    use_structured = structure == "full" and _wants_structured(solver)
    if use_structured:
        prob = var = M = Gb = None
    else:
        prob, var, M, Gb = build(mu0)
    total_time = 0.0
    solves: list[dict] = []
    attempt = 0
    while attempt < len(MARGIN_RETRY_FACTORS):
        delta_value = margin * MARGIN_RETRY_FACTORS[attempt]
        delta.value = delta_value
        rows = _lmi_rows(loop, rho_u) if use_structured else int(M.shape[0])
        report(f"controller: solving LMI {name}, {rows} rows, margin {delta_value:.1e}",
               0.1 + 0.8 * attempt / len(MARGIN_RETRY_FACTORS))
        if use_structured:
            try:
                var, rep = _explained(
                    lambda: _solve_structured(loop, R_u, alpha_c, kappa_c, rho_u, w, delta_value,
                                              mu0, condition_bound, solver_options, name),
                    structure, alpha_c, kappa_c, rho_u, condition_bound)
            except sdp.InaccurateSolveError as exc:
                if solver != sdp.AUTO:
                    raise
                # "auto": the generic path through cvxpy, as for any other LMI
                use_structured = False
                prob, var, M, Gb = build(mu0)
                failed = f"structured: {exc.status}"
                rep = _solve_or_explain(prob, solver, solver_options, name, structure, alpha_c,
                                        kappa_c, rho_u, condition_bound)
                rep = sdp.SolveReport(rep.solver, rep.status, rep.objective, rep.wall_time_s,
                                      rep.options, rep.compile_time_s, rep.solver_time_s,
                                      rep.iterations, (failed,) + tuple(rep.fallbacks))
        else:
            rep = _solve_or_explain(prob, solver, solver_options, name, structure, alpha_c,
                                    kappa_c, rho_u, condition_bound)
        if not use_structured:
            sdp.assert_symmetric_value(M, f"controller LMI {name}")
            sdp.assert_symmetric_value(Gb, "controller gain bound")
        total_time += rep.wall_time_s
        solves.append(_solve_record(rep, delta_value))
        values = _values(var, structure, delta_value, literal_beta)
        design = _assemble(
            loop=loop, structure=structure, name=name, alpha_c=alpha_c, kappa_c=kappa_c,
            rho_u=rho_u, R_u=R_u, N_ff=N_ff, uncertainty=uncertainty, w=w,
            margin=delta_value, rc=rc, rep=rep, total_time=total_time, r=r,
            rows=rows, solves=solves, follows=follows, **values)
        if design.verified:
            break
        attempt += 1
    report("controller: done", 1.0)
    if not design.verified:
        lmi_check, gain_check = design.lmi_check, design.gain_check
        raise NumericalError(
            f"controller LMI {name} solved as optimal but its re-check failed at every margin "
            f"up to {design.margin:.1e}: eigenvalue {lmi_check.eigenvalue.passed}, rigorous "
            f"{lmi_check.rump.passed} (λ_max = {lmi_check.eigenvalue.lambda_max:.3g}, margin "
            f"{design.verify_margin:.3g}); gain bound {gain_check.passed}; ρ(A_c − B̄K_c) = "
            f"{design.spectral_radius:.6f} vs √(1 − α_c) = {np.sqrt(1 - alpha_c):.6f}. "
            "Try another solver")
    return design


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)


def _full_problem(cp, loop: LoopMatrices, R_u, alpha_c, kappa_c, rho_u, w, delta, mu_design,
                  condition_bound: float = CONDITION_BOUND):
    """(33'') with the gain bound at level t, ``X_t ⪰ t I``, ``X_t ⪯ x̄ t I``, μ = μ₀ fixed.

    The margins are posed at the level ``t`` (module docstring, "Margins at the level t"):

        (33'') ⪯ −δ t I,   b_k = 1/(β_k − δ/t)  (k = β, ω, γ),
        [[−κ_c X_t, (R Y)ᵀ], [R Y, −t I]] ⪯ −δ t I,   t I ⪯ X_t ⪯ x̄ t I,

    minimising ``Σ_k c_k β_k = Σ_k c_k (1/b_k + δ/t)``. After the congruence ``s = 1/t`` to the
    stored normalisation ``X_t ⪰ I`` every block of (33') and of the gain bound has the margin
    ``δ`` exactly, whatever ``t`` the solver returns.

    Returns the cvxpy problem, its variables, the (33'') matrix and the gain-bound matrix.
    """
    nz, m = loop.B_bar.shape
    pt = loop.C_tilde.shape[0]
    X = cp.Variable((nz, nz), symmetric=True, name="X_t")
    Y = cp.Variable((m, nz), name="Y")
    t = cp.Variable(nonneg=True, name="t")             # level of the normalisation X_t ⪰ t I
    b_beta = cp.Variable(nonneg=True, name="b_beta")  # 1/(β_t − δ/t)
    has_s = loop.B_s.shape[1] > 0  # the model-following loop has no reference input
    b_omega = cp.Variable(nonneg=True, name="b_omega") if has_s else None
    b_gamma = cp.Variable(nonneg=True, name="b_gamma")
    BB, SS = _sym(loop.B_bar @ loop.B_bar.T), _sym(loop.B_s @ loop.B_s.T)
    EE = _sym(loop.B_eps @ loop.B_eps.T)
    mu = float(mu_design)
    lower = [[-(1 - alpha_c) * X],
             [loop.A_c @ X - loop.B_bar @ Y,
              -X + b_beta * BB + (b_omega * SS if has_s else 0) + b_gamma * EE],
             [loop.C_tilde @ X, None, -mu * np.eye(pt)]]
    sizes = [nz, nz, pt]
    if rho_u > 0:
        lower.append([rho_u * Y, None, None, -mu * np.eye(m)])
        sizes.append(m)
    M = sdp.symmetric_block(lower, sizes)
    Gb = sdp.symmetric_block([[-kappa_c * X], [R_u @ Y, -t * np.eye(m)]], [nz, m])
    w_sum = w["beta"] + w["gamma"] + w["omega"]
    objective = (w["beta"] * cp.inv_pos(b_beta) + w["gamma"] * cp.inv_pos(b_gamma)
                 + (w["omega"] * cp.inv_pos(b_omega) if has_s else 0) + w_sum * delta * cp.inv_pos(t))
    n_M, n_G = M.shape[0], Gb.shape[0]
    cons = [cp.PSD(-M - t * delta * np.eye(n_M)), cp.PSD(-Gb - t * delta * np.eye(n_G)),
            cp.PSD(X - t * np.eye(nz)), cp.PSD(float(condition_bound) * t * np.eye(nz) - X)]
    prob = cp.Problem(cp.Minimize(objective), cons)
    var = dict(X=X, Y=Y, t=t, b_beta=b_beta, b_omega=b_omega, b_gamma=b_gamma, mu=mu)
    return prob, var, M, Gb


def _lmi_rows(loop: LoopMatrices, rho_u: float) -> int:
    """Rows of (33''): ``2 n_z + p_t`` (``+ m`` with the effort penalty)."""
    nz, m = loop.B_bar.shape
    return 2 * nz + loop.C_tilde.shape[0] + (m if rho_u > 0 else 0)


def _wants_structured(solver: str) -> bool:
    """Whether (33'') goes to the structured solver (:mod:`~softtrack_cli.lmi.structured`).

    Asked for by name, or with ``"auto"`` at every size: it is CVXOPT's interior-point method
    with the Schur complement formed from the Kronecker structure of (33''), and it reaches the
    optimum to a relative gap of 1e-6 (bench/bench_synth.py on the trunk: r = 16 in 3 s
    against 12.8 s for CVXOPT through cvxpy and 80–115 s for Clarabel; r = 6 in well under a
    second against 4.8 s for Clarabel). One method at every order also keeps the gains from
    depending on which solver a size picked: the optimum of (33'') is nearly flat, and
    Clarabel, CVXOPT at a gap of 1e-3 and this solver stop at different near-optimal points.
    ``"auto"`` falls back to the cvxpy path (:func:`~softtrack_cli.lmi.sdp.solve`) when it
    does not end "optimal".
    """
    key = str(solver).lower()
    return key in (sdp.STRUCTURED, sdp.AUTO)


class _Solved:
    """A solved value with cvxpy's ``.value`` interface (for :func:`_values`)."""

    def __init__(self, value) -> None:
        self.value = value


def _structured_problem(loop: LoopMatrices, R_u, alpha_c, kappa_c, rho_u, w, delta, mu_design,
                        condition_bound: float):
    """(33'') and its side constraints (:func:`_full_problem`) as a :class:`StructuredLMI`.

    The same problem, term by term: ``−(33'') − δ t I ⪰ 0``, ``−(gain bound) − δ t I ⪰ 0``,
    ``X_t − t I ⪰ 0``, ``x̄ t I − X_t ⪰ 0``, and the epigraphs ``[[s_k, 1], [1, b_k]] ⪰ 0``
    (``s_k ≥ 1/b_k``) of the objective ``Σ_k c_k s_k + (Σ_k c_k) δ s_t``.
    """
    from .structured import StructuredLMI

    nz, m = loop.B_bar.shape
    pt = loop.C_tilde.shape[0]
    sizes = [nz, nz, pt] + ([m] if rho_u > 0 else [])
    N = sum(sizes)
    starts = np.cumsum([0] + sizes)
    E = [np.eye(N)[:, starts[k]:starts[k + 1]] for k in range(len(sizes))]
    mu = float(mu_design)
    pr = StructuredLMI()
    X = pr.variable("X", (nz, nz), symmetric=True)
    Y = pr.variable("Y", (m, nz))
    t = pr.scalar("t")
    has_s = loop.B_s.shape[1] > 0  # the model-following loop has no reference input
    b = {k: pr.scalar(k) for k in ("b_beta", "b_omega", "b_gamma") if has_s or k != "b_omega"}
    main = pr.block("(33'')", N)
    main.add(X, 0.5 * (1.0 - alpha_c) * E[0], E[0])
    main.add(X, -E[1] @ loop.A_c, E[0])
    main.add(Y, E[1] @ loop.B_bar, E[0])
    main.add(X, 0.5 * E[1], E[1])
    main.add(X, -E[2] @ loop.C_tilde, E[0])
    outer = {"b_beta": _sym(loop.B_bar @ loop.B_bar.T), "b_omega": _sym(loop.B_s @ loop.B_s.T),
             "b_gamma": _sym(loop.B_eps @ loop.B_eps.T)}
    outer = {k: v for k, v in outer.items() if k in b}
    for key, G in outer.items():
        main.add_scalar(b[key], -_sym(E[1] @ G @ E[1].T))
    main.add_constant(mu * E[2] @ E[2].T)
    if rho_u > 0:
        main.add(Y, -float(rho_u) * E[3], E[0])
        main.add_constant(mu * E[3] @ E[3].T)
    main.add_scalar(t, -float(delta) * np.eye(N))
    Eg = [np.eye(nz + m)[:, :nz], np.eye(nz + m)[:, nz:]]
    gain = pr.block("gain bound", nz + m)
    gain.add(X, 0.5 * float(kappa_c) * Eg[0], Eg[0])
    gain.add(Y, -Eg[1] @ R_u, Eg[0])
    gain.add_scalar(t, Eg[1] @ Eg[1].T - float(delta) * np.eye(nz + m))
    lower = pr.block("X_t ⪰ t I", nz)
    lower.add(X, 0.5 * np.eye(nz), np.eye(nz))
    lower.add_scalar(t, -np.eye(nz))
    upper = pr.block("X_t ⪯ x̄ t I", nz)
    upper.add(X, -0.5 * np.eye(nz), np.eye(nz))
    upper.add_scalar(t, float(condition_bound) * np.eye(nz))
    e1, e2 = np.diag([1.0, 0.0]), np.diag([0.0, 1.0])
    weights = {}
    w_sum = w["beta"] + w["gamma"] + w["omega"]
    terms = [("beta", b["b_beta"], w["beta"])]
    if has_s:
        terms.append(("omega", b["b_omega"], w["omega"]))
    terms += [("gamma", b["b_gamma"], w["gamma"]), ("level", t, w_sum * float(delta))]
    for key, var, c_k in terms:
        s_k = pr.scalar(f"s_{key}")
        epi = pr.block(f"s_{key} ≥ 1/{var.name}", 2)
        epi.add_constant(np.array([[0.0, 1.0], [1.0, 0.0]]))
        epi.add_scalar(s_k, e1)
        epi.add_scalar(var, e2)
        weights[s_k] = c_k
    pr.minimise(weights)
    return pr


def _solve_structured(loop, R_u, alpha_c, kappa_c, rho_u, w, delta, mu0, condition_bound,
                      solver_options, name):
    """Solve (33'') with :func:`softtrack_cli.lmi.structured.solve`; values as cvxpy's."""
    from . import structured

    pr = _structured_problem(loop, R_u, alpha_c, kappa_c, rho_u, w, delta, mu0, condition_bound)
    opts = dict((solver_options or {}).get(sdp.STRUCTURED, solver_options or {}))
    opts = {k: v for k, v in opts.items() if k not in sdp.SOLVERS and k != sdp.STRUCTURED}
    what = f"controller LMI {name} at α_c = {alpha_c:g}"
    sol = structured.solve(pr, opts)
    rep = sdp.structured_report(sol, what, opts)
    vals = sol.values
    var = {"X": _Solved(vals["X"]), "Y": _Solved(vals["Y"]), "mu": float(mu0)}
    for key in ("t", "b_beta", "b_omega", "b_gamma"):
        var[key] = _Solved(float(vals[key][0, 0])) if key in vals else None
    return var, rep


def _literal_problem(cp, loop: LoopMatrices, R_u, alpha_c, kappa_c, w, delta, literal_beta):
    """The paper's (33) with a block-diagonal ``X_t`` and fixed β_t (always infeasible)."""
    nz, m = loop.B_bar.shape
    r, pt, N = loop.r, loop.p_t, loop.B_D.shape[1]
    ms, ne = loop.B_s.shape[1], loop.B_eps.shape[1]
    X1 = cp.Variable((r, r), symmetric=True, name="X_1")
    X2 = cp.Variable((r, r), symmetric=True, name="X_2")
    X3 = cp.Variable((pt, pt), symmetric=True, name="X_3")
    X = cp.bmat([[X1, np.zeros((r, r)), np.zeros((r, pt))],
                 [np.zeros((r, r)), X2, np.zeros((r, pt))],
                 [np.zeros((pt, r)), np.zeros((pt, r)), X3]])
    Y = cp.Variable((m, nz), name="Y")
    omega = cp.Variable(name="omega_t")
    gamma = cp.Variable(name="gamma_t")
    mu = cp.Variable(name="mu")
    beta = float(literal_beta)
    Wb = cp.bmat([[beta * X1, np.zeros((r, N))], [np.zeros((N, r)), beta * np.eye(N)]])
    Be = cp.hstack([loop.B_bar @ Y[:, :r], loop.B_D])
    lower = [[-(1 - alpha_c) * X],
             [None, -Wb],
             [None, None, -omega * np.eye(ms)],
             [None, None, None, -gamma * np.eye(ne)],
             [loop.A_c @ X - loop.B_bar @ Y, Be, loop.B_s, loop.B_eps, -X],
             [loop.C_tilde @ X, None, None, None, None, -mu * np.eye(pt)]]
    M = sdp.symmetric_block(lower, [nz, r + N, ms, ne, nz, pt])
    Gb = sdp.symmetric_block([[-kappa_c * X], [R_u @ Y, -np.eye(m)]], [nz, m])
    objective = w["gamma"] * gamma + w["omega"] * omega + w["mu"] * mu
    prob = cp.Problem(cp.Minimize(objective),
                      [sdp.negative_definite(M, delta), sdp.negative_definite(Gb, delta),
                       sdp.positive_definite(X, 1.0)])
    return prob, dict(X=X, Y=Y, omega=omega, gamma=gamma, mu=mu), M, Gb


def _values(var: dict, structure: str, delta: float, literal_beta: float) -> dict:
    """Solved values, rescaled to the stored normalisation ``t = 1`` (``X_t ⪰ I``).

    For (33''): ``β_t = δ/t + 1/b_β`` (same for ω, γ) at ``μ = μ₀``, then the congruence
    ``s = 1/t``: ``X_t/t, Y/t, tβ_t = δ + t/b_β, tω_t, tγ_t, μ₀/t`` (``K_c = Y X_t⁻¹`` is
    unchanged).
    """
    X = np.asarray(var["X"].value, float)
    Y = np.asarray(var["Y"].value, float)
    if structure != "full":
        return dict(X=X, Y=Y, beta_t=float(literal_beta), omega_t=float(var["omega"].value),
                    gamma_t=float(var["gamma"].value), mu=float(var["mu"].value), level=1.0)
    t = float(var["t"].value)
    if not t > 0:
        raise NumericalError(f"controller LMI (33'): normalisation level t = {t:g} is not "
                             "positive; the solution cannot be rescaled to X_t ⪰ I")
    inv = {}
    for key in ("b_beta", "b_omega", "b_gamma"):
        if var.get(key) is None:   # no reference input (model-following): ω_t = 0
            inv[key] = 0.0
            continue
        b = float(var[key].value)
        if not b > 0:
            raise NumericalError(f"controller LMI (33'): {key} = {b:g} ≤ 0, so the ISS gain "
                                 "1/b would be infinite; give its objective weight a positive "
                                 "value")
        inv[key] = delta + t / b                  # t · (δ/t + 1/b)
    return dict(X=X / t, Y=Y / t, beta_t=inv["b_beta"], omega_t=inv["b_omega"],
                gamma_t=inv["b_gamma"], mu=float(var["mu"]) / t, level=t)


def _solve_or_explain(prob, solver, solver_options, name, structure, alpha_c, kappa_c, rho_u,
                      condition_bound):
    """:func:`~softtrack_cli.lmi.sdp.solve` on the cvxpy problem, failures explained."""
    return _explained(lambda: sdp.solve(prob, solver, options=solver_options,
                                        what=f"controller LMI {name} at α_c = {alpha_c:g}"),
                      structure, alpha_c, kappa_c, rho_u, condition_bound)


def _explained(solve_lmi, structure, alpha_c, kappa_c, rho_u, condition_bound):
    """Run ``solve_lmi()``; an infeasible or inaccurate solve says which parameter to relax."""
    try:
        return solve_lmi()
    except (sdp.InfeasibleLMIError, sdp.InaccurateSolveError) as exc:
        if structure == "block-diagonal":
            raise sdp.InfeasibleLMIError(
                f"{exc}. The paper's (33) with a block-diagonal X_t is infeasible whenever the "
                "integrator is present (method.md §6): v = (z, 0, 0, 0, z, 0) with "
                "z = (0, 0, x_i) gives vᵀ M v = α_c x_iᵀ X_3 x_i ≥ 0 for every block-diagonal "
                "X_t and every gain (integrator_witness); use structure 'full' (33')") from exc
        relax = (f"lower α_c (now {alpha_c:g}), raise κ_c (now {kappa_c:g}) or the condition "
                 f"bound of X_t (controller.condition_bound, now {condition_bound:g})")
        if isinstance(exc, sdp.InfeasibleLMIError):
            raise sdp.InfeasibleLMIError(f"{exc}; {relax}, or lower ρ_u") from exc
        hint = f" Near the edge of feasibility the solver may fail: {relax}"
        if rho_u > 0:
            hint += (f"; with the effort penalty ρ_u = {rho_u:g} the LMI is badly scaled when "
                     "ρ_u‖K_c‖ is much larger than ‖C̃‖: try a smaller ρ_u")
        raise sdp.InaccurateSolveError(f"{exc}{hint}.", exc.status) from exc


def _solve_record(rep: sdp.SolveReport, margin: float) -> dict:
    """One solve, for ``ControllerDesign.info["solves"]``."""
    return {"solver": rep.solver, "margin": margin, "wall_time_s": rep.wall_time_s,
            "compile_time_s": rep.compile_time_s, "solver_time_s": rep.solver_time_s,
            "iterations": rep.iterations, "fallbacks": list(rep.fallbacks)}


def _assemble(*, X, Y, beta_t, omega_t, gamma_t, mu, level, loop, structure, name, alpha_c,
              kappa_c, rho_u, R_u, N_ff, uncertainty, w, margin, rc, rep, total_time, r, rows,
              solves=(), follows: bool = False) -> ControllerDesign:
    Xv = _sym(np.asarray(X, float))
    K_c = np.linalg.solve(Xv, np.asarray(Y, float).T).T        # Y X⁻¹ (X symmetric)
    vals = dict(beta_t=float(beta_t), omega_t=float(omega_t), gamma_t=float(gamma_t),
                mu=float(mu))
    vm = 0.5 * margin
    if structure == "full":
        lmi_matrix = controller_lmi_matrix(loop, Xv, K_c, alpha_c=alpha_c, rho_u=rho_u, **vals)
    else:
        lmi_matrix = literal_lmi_matrix(loop, Xv, K_c, alpha_c=alpha_c, **vals)
    lmi_check = check_lmi(name, lmi_matrix, vm)
    gain_check = check_lmi("controller gain bound",
                           controller_gain_bound_matrix(Xv, K_c, R_u, kappa_c), vm)
    rho = float(np.max(np.abs(np.linalg.eigvals(loop.A_c - loop.B_bar @ K_c))))
    ev = np.linalg.eigvalsh(Xv)
    if follows:  # K_e = [L, L_i]: the feedback acts on x̂_r − x_r*, so L* = −L
        L, L_star, L_i = K_c[:, :r], -K_c[:, :r], K_c[:, r:]
    else:
        L, L_star, L_i = K_c[:, :r], K_c[:, r:2 * r] - K_c[:, :r], K_c[:, 2 * r:]
    return ControllerDesign(
        K_c=K_c, L=L, L_star=L_star, L_i=L_i,
        X_t=Xv, alpha_c=float(alpha_c), kappa_c=float(kappa_c), rho_u=float(rho_u), u_basis=R_u,
        spectral_radius=rho, loop=loop, feedforward=N_ff, structure=structure,
        uncertainty=uncertainty, weights=w, margin=float(margin), verify_margin=vm,
        lmi_check=lmi_check, gain_check=gain_check, integral_rcond=rc, solver=rep.solver,
        status=rep.status, solve_time_s=total_time,
        info={"lmi_rows": rows, "objective": rep.objective, "solves": list(solves),
              "n_variables": _n_variables(loop, structure),
              "normalisation_level": float(level), "X_t_condition": float(ev[-1] / ev[0])},
        **vals)


def _n_variables(loop: LoopMatrices, structure: str) -> int:
    """Scalar decision variables of the LMI (``X_t`` symmetric, ``Y``, scalars)."""
    nz, m = loop.B_bar.shape
    if structure == "full":
        return nz * (nz + 1) // 2 + m * nz + 4
    r, pt = loop.r, loop.p_t
    return r * (r + 1) + pt * (pt + 1) // 2 + m * nz + 3


def verify_controller(design: ControllerDesign) -> tuple[LMICheck, LMICheck]:
    """Re-check a stored controller design from its matrices alone (method.md §9).

    Returns
    -------
    (LMICheck of (33') or (33), LMICheck of the gain bound), with ``design.verify_margin``.
    """
    vals = dict(alpha_c=design.alpha_c, beta_t=design.beta_t, omega_t=design.omega_t,
                gamma_t=design.gamma_t, mu=design.mu)
    if design.structure == "full":
        M = controller_lmi_matrix(design.loop, design.X_t, design.K_c, rho_u=design.rho_u,
                                  **vals)
        name = "(33')"
    else:
        M = literal_lmi_matrix(design.loop, design.X_t, design.K_c, **vals)
        name = "(33), block-diagonal X_t"
    return (check_lmi(name, M, design.verify_margin),
            check_lmi("controller gain bound",
                      controller_gain_bound_matrix(design.X_t, design.K_c, design.u_basis,
                                                   design.kappa_c),
                      design.verify_margin))
