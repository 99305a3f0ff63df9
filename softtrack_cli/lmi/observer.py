"""Stage ``synth-observer``: the unknown-input PI observer, (11)–(14), (27)–(29) (method.md §5).

The reduced model with uncertainty (8), ``x_r⁺ = A_r x_r + B_r u + B_r d_u + B_r⊥ ε``, is
extended by ``q_d + 1`` blocks that model ``d_u`` as the output of a chain of integrators
(12). The observer (11) is

    [x̂_r; D̂_u]⁺ = A_o [x̂_r; D̂_u] + [B_r; 0] u + K_o (y_m − C_o [x̂_r; D̂_u]),

with error dynamics (14) ``e_o⁺ = (A_o − K_o C_o) e_o + E ε``, ``E = [B_r⊥; 0]``. ``K_o`` comes
from the ISS LMI (29) with a decay rate ``α_o``, a gain bound and a small tie-breaker on
``‖K̃_o‖`` (method.md §5). Before any LMI, :func:`check_detectability` refuses models that no
observer can handle, and says why.

The LMI is solved in coordinates in which ``B_r`` is orthonormal, ``B_r = Q R`` (thin QR),
``d'_u = R d_u``: ``B_r d_u = Q d'_u``, an exact change of basis of each ``d_u`` block, mapped
back afterwards (``K_o = T⁻¹ K'_o``, ``P_o = Tᵀ P'_o T``, ``T = diag(I_r, I_{q_d+1} ⊗ R)``).
The normalisation ``P'_o ⪰ I`` and the gain bound ``K̃'_oᵀ P'_o⁻¹ K̃'_o ≺ κ I`` are posed in
these coordinates. Since (29) in the original coordinates is the congruence
``Sᵀ (29') S``, ``S = diag(T, I, T)``, it is negative definite with the margin
``δ σ_min(S)²`` whenever (29') has the margin ``δ``. The re-checks ask ``δ/2`` in the design
coordinates (the solver meets ``δ`` only to its tolerance) and ``δ σ_min(S)²/4`` in the
model's coordinates (the rest covers the rounding of the back-transformation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sla

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import (
    OBSERVER_LMI_MARGIN as LMI_MARGIN,
    OBSERVER_GAIN_BOUND as GAIN_BOUND,
    GAIN_TIE_BREAK,
    OBSERVER_DECAY_RATE as DECAY_RATE,
    DC_GAIN_RCOND_TOL,
)
from ..errors import DesignImpossibleError, InputError, NumericalError
from ..reduction.types import ReducedModel
from . import sdp
from .verify import Bounded, LMICheck, bounded_block, check_lmi, one_minus

#: Margins tried in turn, as multiples of the margin asked for, when a solution fails its
#: float64 re-check (the solver meets a margin only to its own relative tolerance).
MARGIN_RETRY_FACTORS = (1.0, 10.0, 100.0)
#: Default backing-off factor when α_o is searched: α_o = factor · (largest feasible α_o).
#: At the largest α_o the LMI is on its boundary and γ_o is large; backing off leaves room to
#: make γ_o small.
ALPHA_BACKOFF = 0.8
#: Absolute tolerance of the bisection on α_o.
ALPHA_BISECTION_TOL = 1e-3
#: A mode λ of A_o is unobservable when σ_min/σ_max of [A_o − λI; C_o/‖C_o‖] is below this
#: (PBH test by conditioning; rounding in the reduced matrices is at the 1e-12 level).
PBH_RCOND_TOL = 1e-8
#: I − A_r counts as singular (a reduced mode at z = 1) below this relative σ_min.
UNIT_MODE_TOL = 1e-12
#: Modes with |λ| ≥ 1 − this count as not asymptotically stable in the detectability test.
STABILITY_TOL = 1e-6
#: CVXOPT tolerances for (29), tighter than the tool's CVXOPT defaults (sdp.py, set for the
#: controller's nearly unattained optimum): the optimum of (29) is attained, but degenerate in
#: K_o up to the small tie-breaker, so a relative gap of 1e-3 moved ‖K_o‖ on the beam from 379
#: to 422 (Clarabel: 379.4); at 1e-6 CVXOPT gives 379.3 in 0.3 s, and on the trunk (r = 16)
#: the same γ_o as Clarabel to 1e-6 in 1.0 s instead of 4.5 s.
CVXOPT_OPTIONS = {"reltol": 1e-6, "feastol": 1e-7, "abstol": 1e-7}


@dataclass(frozen=True)
class DetectabilityReport:
    """What :func:`check_detectability` found (it raises when detectability fails).

    Attributes
    ----------
    dc_gain_singular_values : (m,) float
        Singular values of ``C_m (I − A_r)⁻¹ B_r``, largest first (units of y_m per N).
    dc_gain_rcond : float
        Their ratio σ_min/σ_max.
    modes_checked : (k,) complex
        Eigenvalues of ``A_r`` that the PBH test examined (``|λ| ≥`` threshold).
    pbh_rcond : (k,) float
        The PBH conditioning of each.
    threshold : float
        The modulus above which modes were examined.
    """

    dc_gain_singular_values: np.ndarray
    dc_gain_rcond: float
    modes_checked: np.ndarray
    pbh_rcond: np.ndarray
    threshold: float


@dataclass(frozen=True)
class ObserverDesign:
    """An unknown-input PI observer (11) and the evidence behind it.

    Attributes
    ----------
    K_o : (r + N, p_m) float
        Observer gain ``K_o`` in the model's coordinates (rows: ``x̂_r``, then the ``q_d + 1``
        blocks of ``D̂_u``, each of m rows, N per unit of y_m).
    P_o : (r + N, r + N) float
        Lyapunov matrix of (29), exactly symmetric, in the model's coordinates.
    gamma_o : float
        ISS gain ``γ_o`` of (29) with respect to ``ε``.
    alpha_o : float
        Decay rate of (29): ``ρ(A_o − K_o C_o) < √(1 − α_o)``.
    alpha_o_max : float or None
        Largest feasible α_o found by bisection (``None`` when α_o was given).
    spectral_radius : float
        ``ρ(A_o − K_o C_o)``.
    A_o, B_o, C_o, E : arrays
        The extended model (12): ``A_o`` (r+N, r+N), ``B_o = [B_r; 0]`` (r+N, m),
        ``C_o = [C_m, 0]`` (p_m, r+N), ``E = [B_r⊥; 0]`` (r+N, r−m).
    q_d : int
        Order of the disturbance model (number of integrators minus one).
    kappa : float
        Gain-bound constant κ.
    gain_weight : float
        Weight of the ``‖K̃'_o‖_F`` tie-breaker.
    margin : float
        Strict margin δ of the LMIs in the design coordinates, as used (the one asked for, or
        a larger one of :data:`MARGIN_RETRY_FACTORS` when a re-check failed).
    verify_margin : float
        Margin required of the re-checks in the design coordinates, ``δ/2`` (the solver meets
        ``δ`` to its own tolerance only).
    verify_margin_model : float
        Margin required of the re-checks in the model's coordinates,
        ``δ σ_min(S)²/4`` (module docstring).
    d_basis : (m, m) float
        ``R`` of ``B_r = Q R``: the design coordinates are ``d'_u = R d_u``,
        ``T = diag(I_r, I_{q_d+1} ⊗ R)``.
    P_o_design, K_o_design : arrays
        ``P'_o = T⁻ᵀ P_o T⁻¹`` (exactly symmetric) and ``K'_o = T K_o`` as solved.
    gain_norm : float
        ``‖K_o‖₂`` (model coordinates; ``‖K'_o‖₂ < √κ`` in the design coordinates).
    lmi_check, gain_check : LMICheck
        Re-checks of (29) and of the gain bound in the design coordinates, from
        ``P_o_design``, ``K_o_design`` (with ``verify_margin``).
    lmi_check_model, gain_check_model : LMICheck
        The same from ``P_o``, ``K_o`` in the model's coordinates (``verify_margin_model``).
    detectability : DetectabilityReport
    solver : str
    status : str
        ``"optimal"`` (anything else raised).
    solve_time_s : float, s
        Total wall time of all LMI solves (bisection included).
    n_solves : int
        Number of LMIs solved.
    """

    K_o: np.ndarray
    P_o: np.ndarray
    gamma_o: float
    alpha_o: float
    alpha_o_max: float | None
    spectral_radius: float
    A_o: np.ndarray
    B_o: np.ndarray
    C_o: np.ndarray
    E: np.ndarray
    q_d: int
    kappa: float
    gain_weight: float
    margin: float
    verify_margin: float
    verify_margin_model: float
    d_basis: np.ndarray
    P_o_design: np.ndarray
    K_o_design: np.ndarray
    gain_norm: float
    lmi_check: LMICheck
    gain_check: LMICheck
    lmi_check_model: LMICheck
    gain_check_model: LMICheck
    detectability: DetectabilityReport
    solver: str
    status: str
    solve_time_s: float
    n_solves: int

    @property
    def verified(self) -> bool:
        """Both LMIs passed both re-checks and the spectral radius meets the decay rate."""
        return (self.lmi_check.passed and self.gain_check.passed
                and self.lmi_check_model.passed and self.gain_check_model.passed
                and self.spectral_radius < np.sqrt(1.0 - self.alpha_o))


# ----------------------------------------------------------------------------------------
# Building blocks
# ----------------------------------------------------------------------------------------
def extended_model(A_r: np.ndarray, B_r: np.ndarray, C_m: np.ndarray,
                   q_d: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The extended model (12) of the unknown-input observer.

    Parameters
    ----------
    A_r : (r, r) float
    B_r : (r, m) float, per N
    C_m : (p_m, r) float
    q_d : int, ≥ 0
        ``d_u`` is modelled by ``q_d + 1`` chained integrators (``q_d = 0``: constant).

    Returns
    -------
    A_o : (r + N, r + N) float
        ``[[A_r, B̃_r], [0, J]]``, ``B̃_r = [B_r, 0, …, 0]``, ``J`` block upper bidiagonal with
        ``I`` on the diagonal and first superdiagonal; ``N = (q_d + 1) m``.
    B_o : (r + N, m) float
        ``[B_r; 0]``, the input matrix of ``u`` in (11).
    C_o : (p_m, r + N) float
        ``[C_m, 0]``.
    """
    if q_d < 0 or int(q_d) != q_d:
        raise InputError(f"disturbance order q_d must be an integer ≥ 0, got {q_d}")
    r, m = B_r.shape
    nb = int(q_d) + 1
    N = nb * m
    J = np.kron(np.eye(nb) + np.eye(nb, k=1), np.eye(m))
    A_o = np.zeros((r + N, r + N))
    A_o[:r, :r] = A_r
    A_o[:r, r:r + m] = B_r
    A_o[r:, r:] = J
    B_o = np.vstack([B_r, np.zeros((N, m))])
    C_o = np.hstack([C_m, np.zeros((C_m.shape[0], N))])
    return A_o, B_o, C_o


def orthonormal_complement(B_r: np.ndarray, *, rcond_tol: float = DC_GAIN_RCOND_TOL) -> np.ndarray:
    """An orthonormal basis ``B_r⊥`` of the orthogonal complement of range(B_r), (4).

    ``‖ε‖ = ‖B_r⊥ᵀ ρ‖`` and the LMIs do not depend on which orthonormal basis is taken
    (another one is ``B_r⊥ Q`` with ``Q`` orthogonal: a congruence of the ``ε`` block).

    Parameters
    ----------
    B_r : (r, m) float

    Returns
    -------
    (r, r − m) float
        ``B_r⊥ᵀ B_r = 0``, ``B_r⊥ᵀ B_r⊥ = I``.

    Raises
    ------
    DesignImpossibleError
        ``r ≤ m``, or ``B_r`` without full column rank (by conditioning).
    """
    r, m = B_r.shape
    if r <= m:
        raise DesignImpossibleError(
            f"the split (4) of the modelling error needs r > m: the reduced model has r = {r} "
            f"states for m = {m} inputs; raise the reduced order")
    U, s, _ = np.linalg.svd(B_r, full_matrices=True)
    if s[0] == 0 or s[-1] / s[0] < rcond_tol:
        raise DesignImpossibleError(
            f"B_r has no full column rank (σ_min/σ_max = {s[-1] / max(s[0], 1e-300):.2e} < "
            f"{rcond_tol:g}): two inputs act on the reduced model alike; check the cables or "
            "raise the reduced order (modal truncation needs r ≥ 2m, method.md §3)")
    return U[:, m:]


def _unit_scaled(C: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(C, 2)
    return C / norm if norm > 0 else C


def check_detectability(A_r: np.ndarray, B_r: np.ndarray, C_m: np.ndarray, q_d: int = 0, *,
                        alpha_o: float | None = None,
                        dc_gain_rcond_tol: float = DC_GAIN_RCOND_TOL,
                        pbh_rcond_tol: float = PBH_RCOND_TOL) -> DetectabilityReport:
    """Detectability of ``(A_o, C_o)`` (12), judged by conditioning, before any LMI.

    - At the eigenvalue 1 of the disturbance integrators, ``(A_o, C_o)`` is observable iff the
      DC gain ``C_m (I − A_r)⁻¹ B_r`` has full column rank m (the lost constraint (13); the same
      for every ``q_d``, since ``(J − I)D = 0`` leaves only the first block of ``D``).
      Judged by ``σ_min/σ_max ≥ dc_gain_rcond_tol``; needs ``p_m ≥ m``.
    - Every other mode ``λ`` of ``A_r`` with ``|λ| ≥ 1 − STABILITY_TOL`` (or
      ``|λ| ≥ √(1 − α_o)`` when ``α_o`` is given, since an unobservable mode cannot be moved
      and must then decay that fast) must be observable: PBH,
      ``σ_min/σ_max([A_o − λI; C_o/‖C_o‖]) ≥ pbh_rcond_tol``.

    Parameters
    ----------
    A_r : (r, r) float
    B_r : (r, m) float
    C_m : (p_m, r) float
    q_d : int
    alpha_o : float, optional
    dc_gain_rcond_tol, pbh_rcond_tol : float

    Returns
    -------
    DetectabilityReport

    Raises
    ------
    DesignImpossibleError
        Saying which condition fails, for which mode, and suggesting more measured outputs
        (e.g. the cable displacements, which a motor encoder gives).
    """
    r, m = B_r.shape
    p_m = C_m.shape[0]
    hint = ("measure more outputs, e.g. add the cable displacements (the rows H of the "
            "output matrix, method.md §2) to the measured outputs")
    IA = np.eye(r) - A_r
    s_ia = np.linalg.svd(IA, compute_uv=False)
    if s_ia[-1] <= UNIT_MODE_TOL * max(s_ia[0], 1.0):
        raise DesignImpossibleError(
            "the reduced model has a mode at z = 1 (I − A_r is singular), which coincides with "
            "the disturbance integrators of the PI observer: the unknown input d_u and that "
            "mode cannot be told apart; check the reduced model (is it stable?)")
    G0 = C_m @ np.linalg.solve(IA, B_r)
    sv = np.linalg.svd(G0, compute_uv=False)
    if p_m < m:
        sv_full = np.concatenate([sv, np.zeros(m - sv.size)])
        raise DesignImpossibleError(
            f"observer not detectable at z = 1: the DC gain C_m (I − A_r)⁻¹ B_r is {p_m}×{m}, "
            f"so its rank is at most {p_m} < m = {m}: {p_m} measured outputs cannot "
            f"reconstruct {m} unknown inputs d_u (method.md §5, (13)); {hint}. "
            f"DC-gain singular values: {np.array2string(sv_full, precision=3)}")
    rcond = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    if rcond < dc_gain_rcond_tol:
        # the input combination the measurements (nearly) miss: the last right singular vector,
        # with its sign fixed so that its first significant entry is positive
        v_min = np.linalg.svd(G0)[2][-1]
        first = v_min[np.flatnonzero(np.abs(v_min) > 0.1 * np.max(np.abs(v_min)))[0]]
        v_min = v_min * np.sign(first)
        raise DesignImpossibleError(
            f"observer not detectable at z = 1 (judged by conditioning): the DC gain "
            f"C_m (I − A_r)⁻¹ B_r has σ_min/σ_max = {rcond:.2e} < {dc_gain_rcond_tol:g} "
            f"(singular values {np.array2string(sv, precision=3)}); the combination "
            f"{np.array2string(v_min, precision=2, sign='+')} of the unknown inputs d_u (one entry "
            f"per actuator) is (nearly) invisible in the measurements, so the reduced model has "
            f"lost that actuation pattern; {hint}, or raise the reduced order if the full "
            "model's DC gain is better conditioned (method.md §3)")
    threshold = 1.0 - STABILITY_TOL
    if alpha_o is not None:
        threshold = min(threshold, float(np.sqrt(1.0 - alpha_o)))
    A_o, _, C_o = extended_model(A_r, B_r, C_m, q_d)
    Cs = _unit_scaled(C_o)
    lam = np.linalg.eigvals(A_r)
    checked, conds = [], []
    n_o = A_o.shape[0]
    for lj in lam:
        if abs(lj) < threshold or (lj.imag < 0 and np.any(np.isclose(lam, lj.conj()))):
            continue
        M = np.vstack([A_o - lj * np.eye(n_o), Cs])
        s = np.linalg.svd(M, compute_uv=False)
        cond = float(s[-1] / s[0])
        checked.append(lj)
        conds.append(cond)
        if cond < pbh_rcond_tol:
            freq = abs(np.angle(lj)) / (2 * np.pi)
            why = ("not asymptotically stable" if abs(lj) >= 1.0 - STABILITY_TOL else
                   f"slower than the decay rate α_o = {alpha_o:g} allows (|λ| ≥ √(1 − α_o) = "
                   f"{threshold:.4f})")
            raise DesignImpossibleError(
                f"observer not detectable: the mode λ = {lj:.6g} (|λ| = {abs(lj):.6f}, "
                f"{freq:.4g} cycles per sample) is {why} and unobservable from the measured "
                f"outputs (PBH: σ_min/σ_max = {cond:.2e} < {pbh_rcond_tol:g}); {hint}")
    return DetectabilityReport(sv, rcond, np.asarray(checked, dtype=complex),
                               np.asarray(conds), threshold)


# ----------------------------------------------------------------------------------------
# LMI (29) and the gain bound, as cvxpy problems and as float64 re-checks
# ----------------------------------------------------------------------------------------
def observer_lmi_matrix(A_o: np.ndarray, C_o: np.ndarray, E: np.ndarray, P_o: np.ndarray,
                        K_o: np.ndarray, alpha_o: float, gamma_o: float) -> Bounded:
    """The matrix of LMI (29), assembled in float64 with a bound of its rounding errors.

        [[ −(1−α_o) P_o ,   0      ,  (P_o A_o − K̃_o C_o)ᵀ ],
         [  0           ,  −γ_o I  ,  Eᵀ P_o               ],
         [  P_o A_o − K̃_o C_o , P_o E , −P_o               ]],   K̃_o = P_o K_o      (29)

    Parameters
    ----------
    A_o : (n_o, n_o), C_o : (p_m, n_o), E : (n_o, n_e) float
    P_o : (n_o, n_o) float, exactly symmetric
    K_o : (n_o, p_m) float
    alpha_o, gamma_o : float

    Returns
    -------
    Bounded, (2 n_o + n_e) square
        Must be ``≺ 0`` (with a margin) for an ISS observer.
    """
    n_o, n_e = A_o.shape[0], E.shape[1]
    P = Bounded.exact(P_o)
    Kt = P @ Bounded.exact(K_o)
    PAKC = P @ Bounded.exact(A_o) - Kt @ Bounded.exact(C_o)
    return bounded_block(
        [[-(P * one_minus(alpha_o))],
         [None, Bounded.exact(-float(gamma_o) * np.eye(n_e))],
         [PAKC, P @ Bounded.exact(E), -P]],
        [n_o, n_e, n_o])


def gain_bound_matrix(P: np.ndarray, K: np.ndarray, kappa: float,
                      *, left: bool = True) -> Bounded:
    """The gain bound ``[[−κ P, P K], [(P K)ᵀ, −I]]`` (observer) as a :class:`Bounded` matrix.

    With ``left=False`` it is the controller's ``[[−κ_c X, (K X)ᵀ], [K X, −I]]`` with
    ``P = X_t`` and ``K = K_c``. Either way ``≺ 0`` means ``Kᵀ P K ≺ κ I`` (observer) or
    ``K X Kᵀ ≺ κ I`` (controller).
    """
    Pb = Bounded.exact(P)
    n = P.shape[0]
    if left:
        KP = Pb @ Bounded.exact(K)                 # K̃ = P K, (n, p)
        p = K.shape[1]
        return bounded_block([[-(Pb * float(kappa))], [KP.T, Bounded.exact(-np.eye(p))]], [n, p])
    Y = Bounded.exact(K) @ Pb                      # Y = K X, (m, n)
    p = K.shape[0]
    return bounded_block([[-(Pb * float(kappa))], [Y, Bounded.exact(-np.eye(p))]], [n, p])


def _build_problem(A_o: np.ndarray, C_o: np.ndarray, E: np.ndarray, kappa: float,
                   margin: float, gain_weight: float, feasibility: bool):
    import cvxpy as cp

    n_o, p, n_e = A_o.shape[0], C_o.shape[0], E.shape[1]
    alpha = cp.Parameter(nonneg=True, name="alpha_o")
    delta = cp.Parameter(nonneg=True, name="margin", value=margin)
    P = cp.Variable((n_o, n_o), symmetric=True, name="P_o")
    Kt = cp.Variable((n_o, p), name="K_tilde_o")
    gamma = cp.Variable(name="gamma_o")
    PAKC = P @ A_o - Kt @ C_o
    M = sdp.symmetric_block(
        [[-(1 - alpha) * P],
         [None, -gamma * np.eye(n_e)],
         [PAKC, P @ E, -P]],
        [n_o, n_e, n_o])
    G = sdp.symmetric_block([[-kappa * P], [Kt.T, -np.eye(p)]], [n_o, p])
    cons = [sdp.positive_definite(P, 1.0), sdp.negative_definite(M, delta),
            sdp.negative_definite(G, delta)]
    if feasibility:
        obj = cp.Minimize(0)
    else:
        obj = cp.Minimize(gamma + gain_weight * cp.norm(Kt, "fro"))
    prob = cp.Problem(obj, cons)
    return prob, alpha, (P, Kt, gamma, M, G, delta)


def _structured_problem(A_o: np.ndarray, C_o: np.ndarray, E: np.ndarray, kappa: float,
                        alpha: float, margin: float, gain_weight: float):
    """(29), its gain bound and ``P ⪰ I`` with the objective ``γ_o + w ‖K̃‖_F`` as a
    :class:`~softtrack_cli.lmi.structured.StructuredLMI` (the same problem as
    :func:`_build_problem`, term by term):

    - ``−(29) − δI ⪰ 0``: ``[[(1−α)P, 0, −(PA − K̃C)ᵀ], [0, γI, −EᵀP], [−(PA − K̃C), −PE, P]] − δI``;
    - ``−(gain bound) − δI ⪰ 0``: ``[[κP, −K̃], [−K̃ᵀ, I]] − δI``;
    - ``P − I ⪰ 0``;
    - the epigraph ``[[t I, vec K̃], [vec K̃ᵀ, t]] ⪰ 0``, i.e. ``t ≥ ‖K̃‖_F``, minimising ``γ + w t``.
    """
    from .structured import StructuredLMI

    n_o, p, n_e = A_o.shape[0], C_o.shape[0], E.shape[1]
    sizes = [n_o, n_e, n_o]
    N = sum(sizes)
    starts = np.cumsum([0] + sizes)
    S = [np.eye(N)[:, starts[k]:starts[k + 1]] for k in range(3)]
    pr = StructuredLMI()
    P = pr.variable("P", (n_o, n_o), symmetric=True)
    K = pr.variable("K", (n_o, p))
    g = pr.scalar("gamma")
    main = pr.block("(29)", N)
    main.add(P, 0.5 * (1.0 - alpha) * S[0], S[0])
    main.add(P, 0.5 * S[2], S[2])
    main.add_scalar(g, S[1] @ S[1].T)
    main.add(P, -S[2], S[0] @ A_o.T)           # −P A in block (2, 0)
    main.add(K, S[2], S[0] @ C_o.T)            # +K̃ C in block (2, 0)
    main.add(P, -S[2], S[1] @ E.T)             # −P E in block (2, 1)
    main.add_constant(-float(margin) * np.eye(N))
    F = [np.eye(n_o + p)[:, :n_o], np.eye(n_o + p)[:, n_o:]]
    gain = pr.block("gain bound", n_o + p)
    gain.add(P, 0.5 * float(kappa) * F[0], F[0])
    gain.add(K, -F[0], F[1])
    gain.add_constant(F[1] @ F[1].T - float(margin) * np.eye(n_o + p))
    low = pr.block("P ⪰ I", n_o)
    low.add(P, 0.5 * np.eye(n_o), np.eye(n_o))
    low.add_constant(-np.eye(n_o))
    weights = {g: 1.0}
    if gain_weight > 0:
        t = pr.scalar("t")
        M = n_o * p + 1
        epi = pr.block("t ≥ ‖K̃‖_F", M)
        epi.add_scalar(t, np.eye(M))
        for j in range(p):                     # column j of K̃ at rows j n_o … (j+1) n_o − 1
            Lj = np.zeros((M, n_o))
            Lj[j * n_o:(j + 1) * n_o] = np.eye(n_o)
            Rj = np.zeros((M, p))
            Rj[M - 1, j] = 1.0
            epi.add(K, Lj, Rj)
        weights[t] = float(gain_weight)
    pr.minimise(weights)
    return pr


def _solve_structured(A_o, C_o, E, kappa, alpha, margin, gain_weight, solver_options, what):
    """Solve :func:`_structured_problem`; returns ``(P, K̃, γ, SolveReport)``."""
    from . import structured

    pr = _structured_problem(A_o, C_o, E, kappa, alpha, margin, gain_weight)
    opts = dict((solver_options or {}).get(sdp.STRUCTURED, {}))
    sol = structured.solve(pr, opts)
    rep = sdp.structured_report(sol, what, opts)
    v = sol.values
    P = v["P"]
    return 0.5 * (P + P.T), v["K"], float(v["gamma"][0, 0]), rep


def design_observer(
    model: ReducedModel,
    *,
    q_d: int = 0,
    alpha_o: float | None = DECAY_RATE,
    alpha_backoff: float = ALPHA_BACKOFF,
    kappa: float = GAIN_BOUND,
    gain_weight: float = GAIN_TIE_BREAK,
    margin: float = LMI_MARGIN,
    dc_gain_rcond_tol: float = DC_GAIN_RCOND_TOL,
    solver: str = sdp.DEFAULT_SOLVER,
    solver_options: dict | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> ObserverDesign:
    """Design the unknown-input PI observer by LMI (29) (method.md §5).

    Minimises ``γ_o + w ‖K̃'_o‖_F`` subject to (29) ``≺ −δ I``, ``P'_o ⪰ I`` and the gain bound
    ``[[−κ P'_o, K̃'_o], [K̃'_oᵀ, −I]] ≺ −δ I``, in the coordinates where ``B_r`` is orthonormal
    (module docstring); ``K_o = P_o⁻¹ K̃_o`` mapped back.

    Parameters
    ----------
    model : ReducedModel
        Uses ``A`` (r, r), ``B`` (r, m), ``C_m`` (p_m, r).
    q_d : int, ≥ 0
        Disturbance model order (``q_d = 0``: the classical PI observer).
    alpha_o : float in (0, 1), optional
        Decay rate. ``None``: the largest feasible α_o is found by bisection and multiplied by
        ``alpha_backoff``.
    alpha_backoff : float in (0, 1]
    kappa : float, > 0
        Gain-bound constant κ.
    gain_weight : float, ≥ 0
        Weight ``w`` of the tie-breaker.
    margin : float, > 0
        Strict margin δ.
    dc_gain_rcond_tol : float
        Detectability tolerance on the DC gain (:func:`check_detectability`).
    solver : {"auto", "clarabel", "scs", "cvxopt"}
        ``"auto"`` picks by the LMI's size (:func:`~softtrack_cli.lmi.sdp.pick_solver`):
        (29) has ``2 n_o + n_e`` rows (52 on the trunk at r = 16, Clarabel; 82 at r = 26,
        CVXOPT).
    solver_options : dict, optional
    progress : callable(message, fraction), optional

    Returns
    -------
    ObserverDesign

    Raises
    ------
    DesignImpossibleError
        Not detectable (before any LMI), ``r ≤ m``, or (29) infeasible at the α_o asked for
        or at every α_o > 0.
    NumericalError
        A solver status other than optimal / infeasible, or a solution that fails its
        re-check.
    """
    A_r, B_r, C_m = (np.asarray(model.A, float), np.asarray(model.B, float),
                     np.asarray(model.C_m, float))
    r, m = B_r.shape
    if C_m.ndim != 2 or C_m.shape[1] != r or A_r.shape != (r, r):
        raise InputError(f"inconsistent reduced model: A {A_r.shape}, B {B_r.shape}, "
                         f"C_m {C_m.shape}")
    if alpha_o is not None and not 0.0 < alpha_o < 1.0:
        raise InputError(f"decay rate α_o must lie in (0, 1), got {alpha_o}")
    if not 0.0 < alpha_backoff <= 1.0:
        raise InputError(f"alpha_backoff must lie in (0, 1], got {alpha_backoff}")
    if kappa <= 0 or margin <= 0 or gain_weight < 0:
        raise InputError("kappa and margin must be > 0 and gain_weight ≥ 0")

    def report(msg: str, frac: float) -> None:
        if progress is not None:
            progress(msg, frac)

    solver_options = _with_cvxopt_tolerances(solver, solver_options)
    report("observer: detectability", 0.0)
    detect = check_detectability(A_r, B_r, C_m, q_d, alpha_o=alpha_o,
                                 dc_gain_rcond_tol=dc_gain_rcond_tol)
    B_perp = orthonormal_complement(B_r)

    # design coordinates: B_r = Q R, d' = R d
    Q, R = np.linalg.qr(B_r)
    A_od, _, C_od = extended_model(A_r, Q, C_m, q_d)
    A_o, B_o, C_o = extended_model(A_r, B_r, C_m, q_d)
    n_o = A_o.shape[0]
    E = np.vstack([B_perp, np.zeros((n_o - r, r - m))])
    T = sla.block_diag(np.eye(r), np.kron(np.eye(q_d + 1), R))

    total_time = 0.0
    n_solves = 0
    alpha_max = None
    if alpha_o is None:
        feas, a_par, _ = _build_problem(A_od, C_od, E, kappa, margin, gain_weight, True)

        def feasible(a: float) -> bool:
            nonlocal total_time, n_solves
            a_par.value = a
            n_solves += 1
            try:
                rep = sdp.solve(feas, solver, options=solver_options,
                                what=f"observer LMI (29), feasibility at α_o = {a:.4g}")
                total_time += rep.wall_time_s
                return True
            except (sdp.InfeasibleLMIError, sdp.InaccurateSolveError):
                return False

        lo, hi = 0.0, 1.0
        if not feasible(lo):
            raise DesignImpossibleError(
                f"observer LMI (29) is infeasible even at α_o = 0 with the gain bound κ = "
                f"{kappa:g}: no observer gain with K'ᵀP'K' ≺ κI stabilises the error; raise κ "
                "or measure more outputs")
        n_steps = int(np.ceil(np.log2(1.0 / ALPHA_BISECTION_TOL)))
        for k in range(n_steps):
            mid = 0.5 * (lo + hi)
            report(f"observer: bisection on α_o, [{lo:.4f}, {hi:.4f}]", 0.05 + 0.8 * k / n_steps)
            if feasible(mid):
                lo = mid
            else:
                hi = mid
        if lo <= 0.0:
            raise DesignImpossibleError(
                "observer LMI (29) is feasible only at α_o = 0 (within the bisection "
                f"tolerance {ALPHA_BISECTION_TOL:g}); raise κ or measure more outputs")
        alpha_max = lo
        alpha_o = alpha_backoff * lo

    hint = ("lower α_o, raise κ, or let α_o be searched (alpha_o=None)" if alpha_max is None
            else "raise κ or lower alpha_backoff")
    # the structured solver is asked for by name: at large α_o its iterates lose feasibility
    # (status "unknown" on the trunk at α_o ≥ 0.5) where CVXOPT through cvxpy still converges
    use_structured = str(solver).lower() == sdp.STRUCTURED
    prob = None
    fallbacks: list[str] = []
    for factor in MARGIN_RETRY_FACTORS:
        delta_value = margin * factor
        report(f"observer: minimising γ_o at α_o = {alpha_o:.4g}, margin {delta_value:.1e}", 0.9)
        what = f"observer LMI (29) at α_o = {alpha_o:.4g}"
        try:
            if use_structured:
                try:
                    P_d, Kt_d, gamma_d, rep = _solve_structured(A_od, C_od, E, kappa, float(alpha_o),
                                                                delta_value, gain_weight, solver_options, what)
                except sdp.InaccurateSolveError as exc:
                    if str(solver).lower() != sdp.AUTO:
                        raise
                    use_structured = False          # "auto": the generic path, as for any LMI
                    fallbacks.append(f"structured: {exc.status}")
            if not use_structured:
                if prob is None:
                    prob, a_par, (P, Kt, gamma, M, G, delta) = _build_problem(A_od, C_od, E, kappa, margin,
                                                                              gain_weight, False)
                    a_par.value = float(alpha_o)
                delta.value = delta_value
                cvx_solver = sdp.AUTO if str(solver).lower() in (sdp.STRUCTURED, sdp.AUTO) else solver
                rep = sdp.solve(prob, cvx_solver, options=solver_options, what=what)
                sdp.assert_symmetric_value(M, "observer LMI (29)")
                sdp.assert_symmetric_value(G, "observer gain bound")
                P_d, Kt_d, gamma_d = sdp.symmetric_value(P), np.asarray(Kt.value, float), float(gamma.value)
        except sdp.InfeasibleLMIError as exc:
            raise sdp.InfeasibleLMIError(f"{exc}: no observer with decay rate α_o = "
                                         f"{alpha_o:.4g} and gain bound κ = {kappa:g}; "
                                         f"{hint}") from exc
        except sdp.InaccurateSolveError as exc:
            raise sdp.InaccurateSolveError(f"{exc} ({hint})", exc.status) from exc
        total_time += rep.wall_time_s
        n_solves += 1
        K_d = np.linalg.solve(P_d, Kt_d)
        design = _assemble_design(
            K_d=K_d, P_d=P_d, T=T, R=R, A_o=A_o, B_o=B_o, C_o=C_o, A_od=A_od, C_od=C_od, E=E,
            gamma_o=float(gamma_d), alpha_o=float(alpha_o), alpha_max=alpha_max,
            q_d=int(q_d), kappa=float(kappa), gain_weight=float(gain_weight),
            margin=float(delta_value), detect=detect, rep=rep, total_time=total_time,
            n_solves=n_solves)
        if design.verified:
            break
    report("observer: done", 1.0)
    if not design.verified:
        c = design.lmi_check
        raise NumericalError(
            f"observer LMI (29) solved as optimal but its re-check failed: (29) eigenvalue "
            f"{c.eigenvalue.passed}, rigorous {c.rump.passed} (λ_max = "
            f"{c.eigenvalue.lambda_max:.3g}, margin {design.verify_margin:.3g}); in model "
            f"coordinates {design.lmi_check_model.passed}; gain bound "
            f"{design.gain_check.passed}/{design.gain_check_model.passed}; ρ(A_o − K_o C_o) = "
            f"{design.spectral_radius:.6f} vs √(1 − α_o) = {np.sqrt(1 - alpha_o):.6f}, at every "
            f"margin up to {design.margin:.1e}. The solver met the margin only to its own "
            "tolerance: keep a tie-breaker weight > 0 or try another solver")
    return design


def _with_cvxopt_tolerances(solver: str, options: dict | None) -> dict | None:
    """:data:`CVXOPT_OPTIONS` beneath the caller's options, when CVXOPT may be used."""
    key = str(solver).lower()
    user = dict(options or {})
    if key == "cvxopt":
        return {**CVXOPT_OPTIONS, **user}
    if key == sdp.AUTO:
        generic = {k: v for k, v in user.items() if k not in sdp.SOLVERS}
        cvx = {**CVXOPT_OPTIONS, **generic, **dict(user.get("cvxopt", {}))}
        return {**user, "cvxopt": cvx}
    return options


def _assemble_design(*, K_d, P_d, T, R, A_o, B_o, C_o, A_od, C_od, E, gamma_o, alpha_o,
                     alpha_max, q_d, kappa, gain_weight, margin, detect, rep, total_time,
                     n_solves) -> ObserverDesign:
    K_o = np.linalg.solve(T, K_d)
    P_o = T.T @ P_d @ T
    P_o = (P_o + P_o.T) / 2
    s_min = float(np.linalg.svd(T, compute_uv=False)[-1])
    vm = 0.5 * margin
    vm_model = 0.25 * margin * min(1.0, s_min) ** 2
    rho = float(np.max(np.abs(np.linalg.eigvals(A_o - K_o @ C_o))))
    return ObserverDesign(
        K_o=K_o, P_o=P_o, gamma_o=gamma_o, alpha_o=alpha_o, alpha_o_max=alpha_max,
        spectral_radius=rho, A_o=A_o, B_o=B_o, C_o=C_o, E=E, q_d=q_d, kappa=kappa,
        gain_weight=gain_weight, margin=margin, verify_margin=vm, verify_margin_model=vm_model,
        d_basis=R, P_o_design=P_d, K_o_design=K_d,
        gain_norm=float(np.linalg.norm(K_o, 2)),
        lmi_check=check_lmi("(29), design coordinates",
                            observer_lmi_matrix(A_od, C_od, E, P_d, K_d, alpha_o, gamma_o), vm),
        gain_check=check_lmi("observer gain bound, design coordinates",
                             gain_bound_matrix(P_d, K_d, kappa), vm),
        lmi_check_model=check_lmi("(29)", observer_lmi_matrix(A_o, C_o, E, P_o, K_o, alpha_o,
                                                              gamma_o), vm_model),
        gain_check_model=check_lmi("observer gain bound", gain_bound_matrix(P_o, K_o, kappa),
                                   vm_model),
        detectability=detect, solver=rep.solver, status=rep.status, solve_time_s=total_time,
        n_solves=n_solves)


def verify_observer(design: ObserverDesign) -> tuple[LMICheck, LMICheck, LMICheck, LMICheck]:
    """Re-check a stored observer design from its matrices alone (method.md §9).

    Rebuilds the design-coordinate model from ``d_basis`` exactly as the design did
    (``Q = B_r R⁻¹`` is not needed: ``A'_o`` is assembled from ``A_o`` and ``T``).

    Returns
    -------
    (29) and gain bound in the design coordinates (``verify_margin``), then (29) and gain
    bound in the model's coordinates (``verify_margin_model``).
    """
    r = design.A_o.shape[0] - (design.q_d + 1) * design.d_basis.shape[0]
    A_r = design.A_o[:r, :r]
    B_r = design.B_o[:r]
    Q = np.linalg.qr(B_r)[0]
    A_od, _, C_od = extended_model(A_r, Q, design.C_o[:, :r], design.q_d)
    vm, vmm = design.verify_margin, design.verify_margin_model
    return (
        check_lmi("(29), design coordinates",
                  observer_lmi_matrix(A_od, C_od, design.E, design.P_o_design,
                                      design.K_o_design, design.alpha_o, design.gamma_o), vm),
        check_lmi("observer gain bound, design coordinates",
                  gain_bound_matrix(design.P_o_design, design.K_o_design, design.kappa), vm),
        check_lmi("(29)", observer_lmi_matrix(design.A_o, design.C_o, design.E, design.P_o,
                                              design.K_o, design.alpha_o, design.gamma_o), vmm),
        check_lmi("observer gain bound",
                  gain_bound_matrix(design.P_o, design.K_o, design.kappa), vmm),
    )
