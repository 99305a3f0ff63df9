"""H2/H∞ norms and errors against dense Stein solutions and pyMOR (method.md §3, (56))."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from softtrack_cli.fem.modal import lowest_modes
from softtrack_cli.model.descriptor import DiscreteSystem
from softtrack_cli.reduction import norms
from softtrack_cli.reduction.irka import irka, modal_basis
from softtrack_cli.reduction.projection import make_reduced_model, project_backward_euler, reduced_outputs

from test_descriptor import chain_model, dense_AB


def dense_h2(A, B, C):
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    return np.sqrt(np.trace(C @ P @ C.T))


def dense_error(A, B, C, Ar, Br, Cr):
    Ae = sla.block_diag(A, Ar)
    return dense_h2(Ae, np.vstack([B, Br]), np.hstack([C, -Cr]))


def dense_error_sum(A, B, C, Ar, Br, Cr):
    """Σ_k ‖CA^kB − C_rA_r^kB_r‖² summed densely until both responses are below 1e-17 of
    their start: no cancellation, so accurate even for tiny errors (the Stein form above
    cancels: its rounding is ~1e-15 of ‖G‖²)."""
    rho = max(np.abs(np.linalg.eigvals(A)).max(), np.abs(np.linalg.eigvals(Ar)).max())
    steps = int(np.ceil(np.log(1e-17) / np.log(rho))) + 10
    X, Xr, total = B.copy(), Br.copy(), 0.0
    for _ in range(steps):
        D = C @ X - Cr @ Xr
        total += float(np.sum(D * D))
        X, Xr = A @ X, Ar @ Xr
    return np.sqrt(total)


@pytest.fixture(scope="module")
def setup():
    mod = chain_model(n=20, m=2)
    system = DiscreteSystem(mod)
    A, B = dense_AB(mod)
    return system, A, B


@pytest.mark.parametrize("which", ["all", "measured", "tracked"])
def test_full_h2_norm_matches_stein(setup, which):
    system, A, B = setup
    C = system.model.output_matrix(which).toarray()
    ir = norms.impulse_response(system, which)
    assert ir.converged
    ref = dense_h2(A, B, C)
    assert abs(ir.h2_norm - ref) <= 1e-8 * ref
    nrm, steps = norms.h2_norm(system, which)
    assert nrm == pytest.approx(ir.h2_norm, rel=1e-15) and steps == ir.steps
    # the Markov parameters are C A^k B
    for k in (0, 1, 7, 30):
        assert np.allclose(ir.markov[k], C @ np.linalg.matrix_power(A, k) @ B, rtol=0, atol=1e-15)


def test_full_h2_norm_matches_pymor(setup):
    from pymor.models.iosys import LTIModel

    system, A, B = setup
    C = system.model.output_matrix("all").toarray()
    lti = LTIModel.from_matrices(A, B, C, sampling_time=system.model.h)
    ref = lti.h2_norm()
    assert abs(norms.impulse_response(system).h2_norm - ref) <= 1e-8 * ref


def test_impulse_cap_is_reported(setup):
    system, _, _ = setup
    ir = norms.impulse_response(system, max_steps=25)
    assert not ir.converged and ir.steps == 25


def test_h2_errors_match_stein_and_pymor(setup):
    """Several reduced models at once (modal and IRKA, errors from ~0.3 down to ~1e-5)."""
    from pymor.models.iosys import LTIModel

    system, A, B = setup
    mod = system.model
    C = mod.output_matrix("all").toarray()
    full = norms.impulse_response(system)
    _, Phi = lowest_modes(mod.K, mod.M, 6)
    models = []
    for k in (1, 3, 6):
        V = modal_basis(Phi[:, :k])
        Ar, Br, _ = project_backward_euler(mod, V, V)
        models.append((Ar, Br, reduced_outputs(mod, V, "all")))
    for r in (8, 14):
        res = irka(system, r, full=full, tol=1e-9, max_iter=50)
        models.append((res.A, res.B, res.C))
    errs = norms.h2_errors(system, models, full)
    rel = [e.relative for e in errs]
    assert max(rel) > 0.1 and min(rel) < 1e-3  # the range the test claims to cover
    lti = LTIModel.from_matrices(A, B, C, sampling_time=mod.h)
    for (Ar, Br, Cr), e in zip(models, errs):
        ref = dense_error_sum(A, B, C, Ar, Br, Cr)
        assert abs(e.absolute - ref) <= 1e-8 * ref, (e, ref)
        # the Stein form agrees within its own rounding (~1e-15 ‖G‖² on ‖G − G_r‖²)
        ref_stein = dense_error(A, B, C, Ar, Br, Cr)
        assert abs(e.absolute**2 - ref_stein**2) <= 1e-8 * ref_stein**2 + 1e-14 * full.norm_sq
        assert e.reduced_norm == pytest.approx(dense_h2(Ar, Br, Cr), rel=1e-10)
        red = LTIModel.from_matrices(Ar, Br, Cr, sampling_time=mod.h)
        ref_pymor = (lti - red).h2_norm()
        assert abs(e.absolute**2 - ref_pymor**2) <= 1e-8 * ref_pymor**2 + 1e-14 * full.norm_sq
        assert e.relative == pytest.approx(e.absolute / full.h2_norm, rel=1e-14)
        if e.relative > 1e-2:  # the three-term form agrees where it does not cancel
            assert e.three_term_relative == pytest.approx(e.relative, rel=1e-6)


def test_h2_error_of_reduced_model_object(setup):
    system, A, B = setup
    mod = system.model
    res = irka(system, 6, tol=1e-8)
    rm = make_reduced_model(system, res.V, res.W, "irka", design="backward-euler", coordinates="balanced")
    e = norms.h2_error(system, rm)
    C = mod.output_matrix("all").toarray()
    ref = dense_error(A, B, C, rm.A, rm.B, reduced_outputs(mod, rm.V, "all"))
    assert abs(e.absolute - ref) <= 1e-8 * ref
    # coordinates do not change the error
    assert e.relative == pytest.approx(res.h2_error, rel=1e-8)


def test_unstable_reduced_model_has_infinite_error(setup):
    system, _, _ = setup
    C = np.ones((system.model.output_matrix("all").shape[0], 1))
    e = norms.h2_error(system, (np.array([[1.01]]), np.ones((1, 2)), C))
    assert e.absolute == np.inf and e.formula == "unstable"


def test_dc_gains(setup):
    system, A, B = setup
    mod = system.model
    C = mod.output_matrix("all").toarray()
    ref = C @ np.linalg.solve(np.eye(mod.nx) - A, B)
    assert np.allclose(norms.dc_gain(system), ref, rtol=1e-10, atol=0)
    Ar = np.diag([0.5, -0.2])
    Br = np.array([[1.0, 0.0], [0.0, 2.0]])
    Cr = np.array([[1.0, 1.0]])
    assert np.allclose(norms.reduced_dc_gain(Ar, Br, Cr), [[2.0, 2.0 / 1.2]])


def test_hinf_error_against_dense_sweep(setup):
    system, A, B = setup
    mod = system.model
    C = mod.output_matrix("all").toarray()
    _, Phi = lowest_modes(mod.K, mod.M, 2)
    V = modal_basis(Phi)
    Ar, Br, _ = project_backward_euler(mod, V, V)
    Cr = reduced_outputs(mod, V, "all")
    (res,) = norms.hinf_errors(system, [(Ar, Br, Cr)])
    h = mod.h
    f = np.linspace(0, 0.5 / h, 4001)
    z = np.exp(2j * np.pi * f * h)
    err = [np.linalg.norm(C @ np.linalg.solve(zi * np.eye(mod.nx) - A, B)
                          - Cr @ np.linalg.solve(zi * np.eye(Ar.shape[0]) - Ar, Br), 2) for zi in z]
    full = [np.linalg.norm(C @ np.linalg.solve(zi * np.eye(mod.nx) - A, B), 2) for zi in z]
    # the true peak: a fine dense grid, then a bounded maximisation around its best point
    from scipy.optimize import minimize_scalar

    def neg_err(fi):
        zi = np.exp(2j * np.pi * fi * h)
        return -np.linalg.norm(C @ np.linalg.solve(zi * np.eye(mod.nx) - A, B)
                               - Cr @ np.linalg.solve(zi * np.eye(Ar.shape[0]) - Ar, Br), 2)

    j = int(np.argmax(err))
    df = f[1] - f[0]
    opt = minimize_scalar(neg_err, bounds=(max(f[j] - df, 0.0), f[j] + df), method="bounded",
                          options={"xatol": 1e-10})
    peak = max(-opt.fun, max(err))
    # a sweep is a lower bound; the refined peak is within 1 % of the true one
    assert res.absolute <= peak * (1 + 1e-9)
    assert res.absolute >= 0.99 * peak
    assert res.full_peak == pytest.approx(max(full), rel=1e-2)
    assert res.relative == pytest.approx(res.absolute / res.full_peak)
    # the error of the evaluated point is exact
    zi = np.exp(2j * np.pi * res.frequency * h)
    exact = np.linalg.norm(C @ np.linalg.solve(zi * np.eye(mod.nx) - A, B)
                           - Cr @ np.linalg.solve(zi * np.eye(Ar.shape[0]) - Ar, Br), 2)
    assert res.absolute == pytest.approx(exact, rel=1e-9)
