"""Stage certify (method.md §7, §9): the closed loop (22)–(24), the GEVP (35), the invariant
manifold (36), (41) with both normalisations, the polish, the rigorous re-check and the ℓ1
bound.

Test model: the mass chain of test_controller (balanced truncation of the continuous model,
ZOH at h = 0.04 s), built again here so that this file stands alone, with the observer and
controller of stages synth-observer and synth-controller.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from softtrack_cli.errors import InputError
from softtrack_cli.lmi.certificate import certify_iss, verdict
from softtrack_cli.lmi.closed_loop import (
    build_closed_loop,
    reduced_state_rows,
    spectral_radius,
    transformation_T,
)
from softtrack_cli.lmi.controller import design_controller
from softtrack_cli.lmi.iss_verify import lmi35_matrix, verify_iss
from softtrack_cli.lmi.l1_bound import l1_bound
from softtrack_cli.lmi.loop import LoopDesign, loop_design
from softtrack_cli.lmi.observer import design_observer, orthonormal_complement
from softtrack_cli.lmi.polish import polish
from softtrack_cli.lmi.reference import decoupled_reference
from softtrack_cli.lmi.verify import check_lmi, rump_check
from softtrack_cli.reduction.types import ReducedModel

from chain_models import mass_chain

H = 0.04
ETA, S_BAR = 1e-3, 1e-2




@pytest.fixture(scope="module")
def model() -> ReducedModel:
    return mass_chain(4, inputs=(1, 3), meas=(0, 2, 3), track=(1, 3), r=6)


@pytest.fixture(scope="module")
def design(model):
    ref = decoupled_reference(model)
    return loop_design(model, design_observer(model, alpha_o=0.15),
                       design_controller(model, ref), ref)


@pytest.fixture(scope="module")
def cert(design):
    return certify_iss(design, ETA, S_BAR, workspace_level=1.0)


def _verify(design, cert, P=None, Q=None):
    return verify_iss(design, cert.P if P is None else P, cert.alpha, cert.gamma, cert.omega,
                      cert.kappa_tight, cert.kappa_paper, Q=Q)


# ---------------------------------------------------------------------------------------
# the closed loop (22)–(24)
# ---------------------------------------------------------------------------------------
def test_closed_loop_matches_a_simulation_of_the_signals(model, design):
    """(22)–(24) against the signals themselves: reduced plant with d_u and ε, observer (11),
    reference (9), integrator (20), law (15), stepped one sample from random values."""
    loop = build_closed_loop(design)
    r, m, p_t = design.r, design.m, design.p_t
    A_r, B_r = model.A, model.B
    Bp = orthonormal_complement(B_r)
    rng = np.random.default_rng(3)
    x_r, xs, x_i = rng.standard_normal(r), rng.standard_normal(r), rng.standard_normal(p_t)
    xhat, dhat = rng.standard_normal(r), rng.standard_normal(m)
    d_u, eps, s = rng.standard_normal(m), rng.standard_normal(r - m), rng.standard_normal(p_t)
    u = -design.L_star @ xs - design.L @ xhat - dhat - design.L_i @ x_i
    y_m = model.C_m @ x_r
    x_r1 = A_r @ x_r + B_r @ u + B_r @ d_u + Bp @ eps
    obs = np.concatenate([xhat, dhat])
    obs1 = design.A_o @ obs + design.B_o @ u + design.K_o @ (y_m - design.C_o @ obs)
    xs1 = design.A_s @ xs + design.B_s @ s
    x_i1 = x_i + model.C_t @ x_r - design.C_s @ xs
    xi = np.concatenate([x_r - xs, xs, x_i, x_r - xhat, d_u - dhat])
    xi1 = np.concatenate([x_r1 - xs1, xs1, x_i1, x_r1 - obs1[:r], d_u - obs1[r:]])
    pred = loop.G @ xi + loop.B_tilde @ s + loop.E_tilde @ eps
    assert np.allclose(pred, xi1, rtol=1e-12, atol=1e-12)
    # T of (37) maps (x_r, x_r*, x_i, e_o) to ξ; C_x recovers x_r
    zeta = np.concatenate([x_r, xs, x_i, x_r - xhat, d_u - dhat])
    assert np.allclose(transformation_T(design) @ zeta, xi)
    assert np.allclose(reduced_state_rows(design) @ xi, x_r)


# ---------------------------------------------------------------------------------------
# the certificate
# ---------------------------------------------------------------------------------------
def test_stable_well_margined_case_certifies(design, cert):
    assert cert.feasible and cert.proved and cert.certified and cert.reason == ""
    assert cert.spectral_radius_G < 0.97
    assert 0 < cert.alpha < cert.alpha_max == pytest.approx(1 - cert.spectral_radius_G ** 2)
    v = cert.verification
    assert v.proof == "rump-cholesky on (35) from P" and v.lmi.rump.margin_proved >= v.margin > 0
    assert v.tight.passed and v.paper.passed and v.form("tight") == "primal"
    # the dual form in Q = P⁻¹ passes too (it is equivalent)
    assert v.dual_lmi.passed and v.dual_pd.passed and v.dual_tight.passed
    assert np.allclose(cert.P @ cert.Q, np.eye(cert.P.shape[0]), atol=1e-6)
    # the radius is (γη² + ωs̄²)/(κα) with the proved κ (tight: 1 after normalisation)
    assert cert.kappa_tight == 1.0
    assert cert.radius_sq == pytest.approx(
        (cert.gamma * ETA ** 2 + cert.omega * S_BAR ** 2) / cert.alpha, rel=1e-12)
    assert cert.percent_of_workspace == pytest.approx(100 * cert.radius_sq / 1.0)
    # the verdict needs c: without it, proved but not certified
    c2 = certify_iss(design, ETA, S_BAR)
    assert c2.proved and not c2.certified and "workspace level" in c2.reason
    # and a workspace smaller than the manifold is refused, with the numbers
    c3 = certify_iss(design, ETA, S_BAR, workspace_level=0.5 * cert.radius_sq)
    assert c3.proved and not c3.certified and "larger than the workspace" in c3.reason


def test_dissipation_inequality_35_on_random_vectors(design, cert):
    """V(ξ⁺) − (1−α)V(ξ) < γ‖ε‖² + ω‖s*‖² for V = ξᵀPξ (35), sampled, independently of the
    matrix assembly of the re-check."""
    loop = build_closed_loop(design)
    rng = np.random.default_rng(0)
    P = cert.P
    for _ in range(500):
        x = rng.standard_normal(loop.G.shape[0])
        s = rng.standard_normal(loop.B_tilde.shape[1])
        e = rng.standard_normal(loop.E_tilde.shape[1])
        xn = loop.G @ x + loop.B_tilde @ s + loop.E_tilde @ e
        assert xn @ P @ xn - (1 - cert.alpha) * (x @ P @ x) < cert.gamma * e @ e + cert.omega * s @ s


def test_manifold_is_invariant_and_attracting_in_a_simulation(design, cert):
    """(36), (41): with ‖ε_k‖ = η, ‖s*_k‖ = s̄ (worst-case-like, random directions), the loop
    from a far start enters {ξᵀPξ ≤ ρ} and ‖x_r‖² stays below the radius from then on."""
    loop = build_closed_loop(design)
    Cx = reduced_state_rows(design)
    rho = (cert.gamma * ETA ** 2 + cert.omega * S_BAR ** 2) / cert.alpha
    rng = np.random.default_rng(1)
    xi = rng.standard_normal(loop.G.shape[0])
    xi *= 10 * np.sqrt(rho / (xi @ cert.P @ xi))                     # V = 100 ρ: outside
    entered = None
    for k in range(3000):
        e = rng.standard_normal(loop.E_tilde.shape[1])
        s = rng.standard_normal(loop.B_tilde.shape[1])
        xi = (loop.G @ xi + loop.B_tilde @ (S_BAR * s / np.linalg.norm(s))
              + loop.E_tilde @ (ETA * e / np.linalg.norm(e)))
        V = xi @ cert.P @ xi
        if entered is None and V <= rho:
            entered = k
        if entered is not None:
            assert V <= rho * (1 + 1e-9)
            assert np.sum((Cx @ xi) ** 2) <= cert.radius_sq_tight * (1 + 1e-9)
    assert entered is not None and entered < 2000


def test_stein_reduction_matches_the_sdp_of_35(design, cert):
    """The closed-form optimum at fixed α (two Stein equations) against Clarabel on (35)
    itself: the SDP cannot do better (it is the same problem), and gets within its margin."""
    for norm in ("tight", "paper"):
        st = certify_iss(design, ETA, S_BAR, alpha=cert.alpha, normalisation=norm,
                         with_l1=False)
        sd = certify_iss(design, ETA, S_BAR, alpha=cert.alpha, normalisation=norm,
                         solver="clarabel", with_l1=False)
        assert st.proved and sd.proved                                 # the polish made it exact
        assert st.radius_sq <= sd.radius_sq * (1 + 1e-4)
        assert sd.radius_sq == pytest.approx(st.radius_sq, rel=1e-2)


def test_alpha_search_finds_the_best_alpha(design, cert):
    """The radius at the α found is not beaten on a fine grid of fixed α."""
    grid = np.linspace(0.05, 0.95, 10) * cert.alpha_max
    radii = [certify_iss(design, ETA, S_BAR, alpha=a, with_l1=False).radius_sq for a in grid]
    assert cert.radius_sq <= min(radii) * (1 + 1e-6)
    # α outside (0, 1 − ρ(G)²) is infeasible, and says so
    bad = certify_iss(design, ETA, S_BAR, alpha=min(0.999, cert.alpha_max * 1.01))
    assert not bad.feasible and not bad.certified and "infeasible" in bad.reason


def test_tight_manifold_never_larger_than_the_papers(design):
    for eta, s_bar in ((1e-3, 1e-2), (1e-2, 1e-4), (1e-3, 0.0), (0.0, 1e-2)):
        for norm in ("tight", "paper"):
            c = certify_iss(design, eta, s_bar, normalisation=norm, with_l1=False)
            assert c.proved
            assert c.radius_sq_tight <= c.radius_sq_paper
        t = certify_iss(design, eta, s_bar, with_l1=False)
        p = certify_iss(design, eta, s_bar, normalisation="paper", with_l1=False)
        assert t.radius_sq <= p.radius_sq                  # each optimised on its own
        # the unverified optimum of the paper's normalisation is reached up to the slack
        assert t.radius_sq_paper_optimised <= p.radius_sq <= 1.1 * t.radius_sq_paper_optimised
    # and strictly smaller here: the paper's λ_min sees the observer and integrator states
    assert t.radius_sq < 0.5 * p.radius_sq


def test_toolbox_fixed_variant(design):
    c = certify_iss(design, ETA, S_BAR, variant="fixed", workspace_level=1.0)
    assert (c.alpha, c.omega, c.gamma) == (0.05, 1.0, 7.0)
    assert c.proved
    assert c.radius_sq == pytest.approx(
        (7.0 * ETA ** 2 + 1.0 * S_BAR ** 2) / (0.05 * c.kappa_tight), rel=1e-12)
    opt = certify_iss(design, ETA, S_BAR, with_l1=False)
    assert opt.radius_sq <= c.radius_sq


# ---------------------------------------------------------------------------------------
# tampering: the re-check is independent of the solver
# ---------------------------------------------------------------------------------------
def test_tampered_P_fails_the_rigorous_check(design, cert):
    assert _verify(design, cert).lmi.passed
    # a P scaled up by 0.01 % would claim a 0.01 % smaller manifold with the same γ, ω
    for P in (cert.P * 1.0001, cert.P + 1e-3 * np.max(cert.P) * np.eye(cert.P.shape[0])):
        v = _verify(design, cert, P)
        assert not v.lmi.rump.passed and not v.lmi.eigenvalue.passed and v.proof == "none"
    # a P not normalised as claimed fails the normalisation proof
    v = _verify(design, cert, cert.P * 0.999)
    assert not v.tight.passed and not v.paper.passed
    # the same in the dual form: Q = P⁻¹ scaled down (P up) fails (35), scaled up fails the
    # normalisation
    for f, what in ((1.0001, "lmi"), (1 / 1.001, "norm")):
        v = _verify(design, cert, P=cert.P * f, Q=cert.Q / f)
        assert not v.passed("tight") and v.form("tight") is None
        if what == "lmi":
            assert not v.dual_lmi.rump.passed and not v.dual_lmi.eigenvalue.passed
        else:
            assert v.dual_lmi.passed and not v.dual_tight.passed


@pytest.mark.parametrize("name", ["L", "L_star", "L_i", "K_o"])
@pytest.mark.parametrize("factor", [1.01, 0.99])
def test_tampered_gains_fail_the_rigorous_check(design, cert, name, factor):
    tampered = dataclasses.replace(design, **{name: getattr(design, name) * factor})
    v = _verify(tampered, cert, Q=cert.Q)
    assert not v.lmi.rump.passed and not v.lmi.eigenvalue.passed
    assert not v.dual_lmi.rump.passed and not v.dual_lmi.eigenvalue.passed
    assert not v.passed("tight") and v.proof == "none"


def test_unstable_loop_fails_through_the_gevp(design):
    unstable = dataclasses.replace(design, L_i=-design.L_i)     # integrator with the wrong sign
    assert spectral_radius(build_closed_loop(unstable).G) > 1
    c = certify_iss(unstable, ETA, S_BAR, workspace_level=1.0)
    assert not c.feasible and not c.certified and "unstable" in c.reason
    for solver in ("stein", "clarabel"):
        assert not certify_iss(unstable, ETA, S_BAR, workspace_level=1.0,
                               solver=solver).certified


def test_assembly_error_radius_covers_the_exact_matrix(design, cert):
    """The Bounded assembly of (35) against a float128-free check: recomputing ΘᵀPΘ in a
    different order stays within the radius."""
    M = lmi35_matrix(design, cert.P, cert.alpha, cert.gamma, cert.omega)
    loop = build_closed_loop(design)
    Th = np.hstack([loop.G, loop.B_tilde, loop.E_tilde])
    alt = np.einsum("ki,kl,lj->ij", Th, cert.P, Th, optimize=False)
    n = cert.P.shape[0]
    alt[:n, :n] -= (1 - cert.alpha) * cert.P
    k = Th.shape[1] - n
    alt[n:, n:] -= np.diag(np.r_[np.full(loop.B_tilde.shape[1], cert.omega),
                                 np.full(loop.E_tilde.shape[1], cert.gamma)])
    assert np.array_equal(M.mid, M.mid.T)
    assert np.all(np.abs(alt - M.mid) <= M.rad)
    assert k == loop.B_tilde.shape[1] + loop.E_tilde.shape[1]


# ---------------------------------------------------------------------------------------
# Rump's criterion at the edge
# ---------------------------------------------------------------------------------------
def _exact_spectrum_matrix(lam: np.ndarray) -> np.ndarray:
    """``H diag(λ) H / 64`` with the 64×64 Sylvester–Hadamard ``H``: every product and sum is
    exact in binary64 when the λ are multiples of 2⁻⁴⁰ in [−1, 1], so the eigenvalues of the
    float matrix are exactly λ."""
    Hd = np.array([[1.0]])
    for _ in range(6):
        Hd = np.block([[Hd, Hd], [Hd, -Hd]])
    A = (Hd * lam[None, :]) @ Hd.T / 64.0
    return A


def test_rump_accepts_1e_10_and_refuses_minus_1e_14():
    """A proof that M ≺ 0 (the direction that matters for (35)): accept λ_max(M) = −2⁻³³ ≈
    −1.2e-10 relative to ‖M‖ = 1, refuse λ_max(M) = +2⁻⁴⁶ ≈ +1.4e-14 (a matrix that is not
    negative definite). In terms of −M: smallest eigenvalue +1e-10 accepted, −1e-14 refused
    (issue 6 states the signs the other way round in one place; this is the meaningful
    direction)."""
    rng = np.random.default_rng(5)
    base = np.round(rng.uniform(0.05, 1.0, 64) * 2 ** 20) / 2 ** 20
    base[0] = 1.0
    for lam_min, ok in ((2.0 ** -33, True), (-(2.0 ** -46), False), (0.0, False)):
        lam = base.copy()
        lam[17] = lam_min
        A = _exact_spectrum_matrix(lam)
        assert np.array_equal(A, A.T)
        # exactness of the construction: H A H / 64 gives diag(λ) back exactly
        Hd = np.array([[1.0]])
        for _ in range(6):
            Hd = np.block([[Hd, Hd], [Hd, -Hd]])
        assert np.array_equal(Hd @ A @ Hd / 64.0, np.diag(lam))
        M = -A
        assert rump_check(M, 0.0).passed is ok
        assert check_lmi("edge", M, 0.0).passed is ok


# ---------------------------------------------------------------------------------------
# polish and ℓ1 bound
# ---------------------------------------------------------------------------------------
def test_polish_gives_the_smallest_multipliers(design, cert):
    """For the stored P, the Schur step of method.md §7, recomputed here: (35) ⇔
    diag(ωI, γI) ≻ N; the polished ω is minimal for its γ (1e-5 less breaks (35)), and the
    polished γ minimises γη² + ω(γ)s̄² (5 % either way costs more)."""
    loop = build_closed_loop(design)
    slack = 1e-7
    pol = polish(loop, cert.P, cert.alpha, ETA, S_BAR, slack=slack)
    P, G, a = cert.P, loop.G, cert.alpha
    W = np.hstack([loop.B_tilde, loop.E_tilde])
    ms = loop.B_tilde.shape[1]
    S = (1 - a) * P - G.T @ P @ G
    N = W.T @ P @ W + W.T @ P @ G @ np.linalg.solve(S, G.T @ P @ W)
    Nss, Nse, Nee = N[:ms, :ms], N[:ms, ms:], N[ms:, ms:]

    def omega_of(g):
        Z = Nss + Nse @ np.linalg.solve(g * np.eye(Nee.shape[0]) - Nee, Nse.T)
        return np.linalg.eigvalsh((Z + Z.T) / 2)[-1]

    assert pol.gamma > np.linalg.eigvalsh(Nee)[-1] == pytest.approx(pol.gamma_min)
    assert pol.omega == pytest.approx((1 + slack) * omega_of(pol.gamma), rel=1e-9)
    lam = lambda g, w: np.linalg.eigvalsh(lmi35_matrix(design, P, a, g, w).mid)[-1]  # noqa: E731
    assert lam(pol.gamma, pol.omega) < 0
    assert lam(pol.gamma, pol.omega * (1 - 1e-5)) > 0
    phi = lambda g: g * ETA ** 2 + omega_of(g) * S_BAR ** 2  # noqa: E731
    g_min = pol.gamma_min
    grid = g_min * (1 + np.logspace(-6, 1, 60))
    assert phi(pol.gamma) <= min(phi(g) for g in grid) * (1 + 1e-6)
    assert pol.objective == pytest.approx(phi(pol.gamma), rel=1e-6)


def test_polish_repairs_a_perturbed_point(design, cert):
    """A P off the optimum (the stored one plus ΔP with (1−α)ΔP − GᵀΔPG = E ⪰ 0 random,
    ‖ΔP‖ = 1e-3‖P‖) fails (35) with the stored γ, ω; the polish makes it an exact
    certificate again."""
    loop = build_closed_loop(design)
    rng = np.random.default_rng(2)
    F = rng.standard_normal(cert.P.shape)
    dP = sla.solve_discrete_lyapunov(loop.G.T / np.sqrt(1 - cert.alpha),
                                     F @ F.T / (1 - cert.alpha))
    dP = (dP + dP.T) / 2
    P = cert.P + 1e-3 * np.linalg.norm(cert.P, 2) / np.linalg.norm(dP, 2) * dP
    P = (P + P.T) / 2
    assert not _verify(design, cert, P).lmi.passed
    pol = polish(loop, P, cert.alpha, ETA, S_BAR)
    M = lmi35_matrix(design, P, cert.alpha, pol.gamma, pol.omega)
    assert check_lmi("(35)", M, 0.0).passed


def test_l1_bound_is_a_valid_bound_from_rest(design, cert):
    """From rest, with ‖ε_k‖ ≤ η and ‖s*_k‖ ≤ s̄: the worst case of the bound is reached by
    inputs aligned with the impulse response; random bounded inputs stay below it, and a
    sign-aligned input for one output direction comes close."""
    loop = build_closed_loop(design)
    Cx = reduced_state_rows(design)
    b = cert.l1
    assert b is not None and b.contraction < 1 and b.tail_bound <= 1e-6 * (b.sum_eps + b.sum_ref)
    rng = np.random.default_rng(4)
    xi = np.zeros(loop.G.shape[0])
    worst = 0.0
    for _ in range(1500):
        e, s = rng.standard_normal(loop.E_tilde.shape[1]), rng.standard_normal(loop.B_tilde.shape[1])
        xi = loop.G @ xi + loop.B_tilde @ (S_BAR * s / np.linalg.norm(s)) + loop.E_tilde @ (
            ETA * e / np.linalg.norm(e))
        worst = max(worst, float(np.linalg.norm(Cx @ xi)))
    assert worst <= b.sup_x_r
    # the bound is the sum of ‖C G^j W‖: check the first terms against direct powers
    direct = sum(np.linalg.norm(Cx @ np.linalg.matrix_power(loop.G, j) @ loop.E_tilde, 2)
                 for j in range(b.terms))
    assert direct <= b.sum_eps <= direct * (1 + 1e-5)
    # its size next to (35): the same order (method.md §7: within 10 % on the trunk)
    assert 0.2 < b.radius_sq / cert.radius_sq < 5


def test_l1_bound_refuses_an_unstable_loop(design):
    unstable = dataclasses.replace(design, L_i=-design.L_i)
    loop = build_closed_loop(unstable)
    with pytest.raises(Exception, match="not stable"):
        l1_bound(loop, reduced_state_rows(unstable), ETA, S_BAR)


# ---------------------------------------------------------------------------------------
# options and the verdict
# ---------------------------------------------------------------------------------------
def test_bad_options_are_refused(design):
    with pytest.raises(InputError):
        certify_iss(design, ETA, S_BAR, normalisation="loose")
    with pytest.raises(InputError):
        certify_iss(design, ETA, S_BAR, variant="guess")
    with pytest.raises(InputError):
        certify_iss(design, -1.0, S_BAR)
    with pytest.raises(InputError):
        certify_iss(design, ETA, S_BAR, workspace_level=0.0)


def test_full_uncertainty_option(design):
    """``uncertainty="full"``: ε is the whole residual (identity input), a larger input set,
    so the manifold for the same η can only grow."""
    a = certify_iss(design, ETA, S_BAR, with_l1=False)
    b = certify_iss(design, ETA, S_BAR, uncertainty="full", with_l1=False)
    assert b.proved and b.radius_sq >= a.radius_sq * (1 - 1e-6)
    assert build_closed_loop(design, uncertainty="full").E_tilde.shape[1] == design.r


def test_verdict_levels(cert):
    assert verdict(cert, 0.8, 0.9, True).level == "robot"
    v = verdict(cert, 0.8, 1.14, True)
    assert v.level == "design-model" and not v.certified_for_robot
    assert any("1.14" in s for s in v.reasons)
    assert verdict(cert, 0.8, 0.9, False).level == "design-model"
    assert verdict(cert, 1.02, 0.9, True).level == "none"
    failed = dataclasses.replace(cert, workspace_level=cert.radius_sq / 2)
    assert verdict(failed, 0.8, 0.9, True).level == "none"


# ---------------------------------------------------------------------------------------
# regression: the trunk's designed loop (r = 16), near the boundary of (35)
# ---------------------------------------------------------------------------------------
TRUNK_FIXTURE = Path(__file__).parent / "data" / "certify_trunk_loop.npz"
TRUNK_S_BAR = 0.005


@pytest.fixture(scope="module")
def trunk():
    """The stored matrices of the trunk's LMI observer + LMI controller loop: ρ(G) = 0.94998,
    cond(P) ≈ 2e8 at the optimum, the optimal α at the α-search cap (0.98 α_max)."""
    z = np.load(TRUNK_FIXTURE)
    r = z["A"].shape[0]
    red = ReducedModel(A=z["A"], B=z["B"], C_m=z["C_m"], C_t=z["C_t"], V=np.eye(r),
                       W=np.eye(r), h=float(z["h"]), method="irka", design="zoh")
    d = LoopDesign(reduced=red, A_o=z["A_o"], B_o=z["B_o"], C_o=z["C_o"], K_o=z["K_o"],
                   q_d=int(z["q_d"]), A_s=z["A_s"], B_s=z["B_s"], C_s=z["C_s"], L=z["L"],
                   L_star=z["L_star"], L_i=z["L_i"], feedforward=None,
                   alpha_o=float(z["alpha_o"]), alpha_c=float(z["alpha_c"]))
    return d, float(z["eta"]), float(z["workspace_level"])


def _dual_35_holds(design, cert, s_bar, eta):
    """Independent plain check of (35) in Q = P⁻¹ (module docstring): Q − ĜQĜᵀ −
    B̃B̃ᵀ/ω − ẼẼᵀ/γ ≻ 0, Ĝ = G/√(1−α), by eigenvalues after scaling by diag(Q)^-1/2."""
    loop = build_closed_loop(design)
    Gh = loop.G / np.sqrt(1 - cert.alpha)
    Q = cert.Q
    R = (Q - Gh @ Q @ Gh.T - loop.B_tilde @ loop.B_tilde.T / cert.omega
         - loop.E_tilde @ loop.E_tilde.T / cert.gamma)
    d = 1 / np.sqrt(np.diag(Q))
    return np.linalg.eigvalsh(d[:, None] * (R + R.T) / 2 * d[None, :])[0] > 0


def test_trunk_loop_near_the_boundary_is_proved(trunk):
    """The α search ends at 0.98 α_max, where the polish of P (cond 2e8) used to fail and the
    polished point sat on the boundary of (35): now a proved certificate whose radius is
    that of the proved γ, ω, α, κ, larger than c here (an honest 'not certified')."""
    d, eta, c = trunk
    cert = certify_iss(d, eta, TRUNK_S_BAR, workspace_level=c, with_l1=False)
    assert cert.spectral_radius_G == pytest.approx(0.94998, abs=1e-5)
    assert cert.proved and 0 < cert.alpha < cert.alpha_max
    v = cert.verification
    assert v.form("tight") is not None and v.margin > 0
    assert (v.dual_lmi.rump.passed and v.dual_lmi.rump.margin_proved >= v.margin) or \
        (v.lmi.rump.passed and v.lmi.rump.margin_proved >= v.margin)
    assert cert.info["backoff"] and cert.info["multipliers"] in ("stein", "polish")
    assert _dual_35_holds(d, cert, TRUNK_S_BAR, eta)
    assert cert.radius_sq == pytest.approx(
        (cert.gamma * eta ** 2 + cert.omega * TRUNK_S_BAR ** 2)
        / (cert.alpha * cert.kappa_tight), rel=1e-12)
    # the back-off costs little: within 1e-3 of the unverified Stein optimum at this α
    fixed = certify_iss(d, eta, TRUNK_S_BAR, alpha=cert.alpha, with_l1=False)
    assert fixed.proved and fixed.radius_sq == pytest.approx(cert.radius_sq, rel=1e-9)
    assert cert.radius_sq > c and not cert.certified
    assert "larger than the workspace" in cert.reason


@pytest.mark.parametrize("alpha", [0.02, 0.05, 0.08])
def test_trunk_loop_fixed_alpha_is_proved(trunk, alpha):
    d, eta, c = trunk
    cert = certify_iss(d, eta, TRUNK_S_BAR, workspace_level=c, alpha=alpha, with_l1=False)
    assert cert.proved and cert.alpha == alpha
    assert _dual_35_holds(d, cert, TRUNK_S_BAR, eta)
    # smaller α gives a larger manifold here (the radius falls towards α_max)
    assert cert.radius_sq > certify_iss(d, eta, TRUNK_S_BAR, with_l1=False).radius_sq


def test_alpha_where_no_proof_succeeds_is_skipped(trunk, monkeypatch):
    """An α whose re-check fails is an infeasible point of the search: the next best α is
    proved instead, no exception."""
    import softtrack_cli.lmi.certificate as cm

    d, eta, c = trunk
    real = cm.verify_iss                              # as certify_iss calls it
    a_max = 1 - spectral_radius(build_closed_loop(d).G) ** 2

    def failing_near_edge(design, P, alpha, *args, **kw):
        if alpha > 0.9 * a_max:
            kw["margin_rel"] = 10.0                   # no negative definite matrix meets it
        return real(design, P, alpha, *args, **kw)

    monkeypatch.setattr(cm, "verify_iss", failing_near_edge)
    cert = cm.certify_iss(d, eta, TRUNK_S_BAR, workspace_level=c, with_l1=False)
    assert cert.proved and cert.alpha <= 0.9 * a_max
    log = cert.info["alpha_candidates"]
    assert log[0][1] == "not proved" and log[0][0] > 0.9 * a_max and log[-1][1] == "proved"


def test_verdict_lists_every_reason(cert):
    """A loop that fails both the ISS certificate and the robot check says both."""
    failed = dataclasses.replace(cert, feasible=False, reason="the manifold exceeds the workspace")
    v = verdict(failed, 0.9, 1.08, True)
    assert v.level == "none" and not v.certified_for_robot
    assert any("manifold" in r for r in v.reasons)
    assert any("accurate plant is unstable" in r and "1.080000" in r for r in v.reasons)
    robot_only = verdict(cert, 0.9, 1.08, True)
    assert robot_only.level == "design-model" and not robot_only.certified_for_robot
    assert verdict(cert, 0.9, 0.95, True).certified_for_robot == cert.certified
