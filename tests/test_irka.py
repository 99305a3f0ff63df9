"""Discrete-time MIMO IRKA: interpolation conditions, exactness, honest convergence (method.md §3)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.errors import InputError
from softtrack_cli.fem.modal import lowest_modes
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction import norms
from softtrack_cli.reduction.irka import irka
from softtrack_cli.reduction.projection import make_reduced_model, reduced_outputs

from test_descriptor import chain_model, dense_AB


def G_r(A, B, C, z):
    return C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B)


def dG_r(A, B, C, z):
    R = np.linalg.inv(z * np.eye(A.shape[0]) - A)
    return -C @ R @ R @ B


def pole_triples(A, B, C):
    lam, X = np.linalg.eig(A)
    return 1.0 / lam, np.linalg.solve(X, B.astype(complex)), C @ X


def rel(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


@pytest.fixture(scope="module")
def chain():
    system = DiscreteSystem(chain_model(n=12, m=2))
    return system, norms.impulse_response(system)


def test_tangential_interpolation_at_used_shifts(chain):
    """By construction (any iterate): G(σ_i)b̂_i = G_r(σ_i)b̂_i, ĉ_iᵀG(σ_i) = ĉ_iᵀG_r(σ_i),
    ĉ_iᵀG'(σ_i)b̂_i = ĉ_iᵀG_r'(σ_i)b̂_i at the shifts and directions that built V, W."""
    system, full = chain
    res = irka(system, 6, full=full, max_iter=3)
    for i, s in enumerate(res.shifts):
        b, c = res.right_directions[i], res.left_directions[:, i]
        G, Gr = system.transfer(s, "all"), G_r(res.A, res.B, res.C, s)
        assert rel(Gr @ b, G @ b) < 1e-9
        assert rel(c @ Gr, c @ G) < 1e-9
        dG, dGr = system.transfer_derivative(s, "all"), dG_r(res.A, res.B, res.C, s)
        assert abs(c @ dGr @ b - c @ dG @ b) < 1e-8 * abs(c @ dG @ b)


@pytest.mark.parametrize("r", [2, 6, 8])
def test_h2_optimality_conditions_at_convergence(chain, r):
    """At the fixed point the shifts are 1/λ_i of the reduced model itself, with its own
    directions b̂ = (X⁻¹B_r)ᵀ, ĉ = C_rX: the discrete H2-optimality conditions hold."""
    system, full = chain
    res = irka(system, r, full=full, tol=1e-10, max_iter=80, patience=None)
    assert res.converged
    sig, bhat, chat = pole_triples(res.A, res.B, res.C)
    assert np.all(np.abs(sig) > 1)  # mirror images of stable poles
    for i, s in enumerate(sig):
        b, c = bhat[i], chat[:, i]
        G, Gr = system.transfer(s, "all"), G_r(res.A, res.B, res.C, s)
        assert rel(Gr @ b, G @ b) < 1e-6
        assert rel(c @ Gr, c @ G) < 1e-6
        dG, dGr = system.transfer_derivative(s, "all"), dG_r(res.A, res.B, res.C, s)
        assert abs(c @ dGr @ b - c @ dG @ b) < 1e-6 * abs(c @ dG @ b)


def test_best_iterate_and_history(chain):
    system, full = chain
    res = irka(system, 4, full=full, tol=1e-14, max_iter=15, patience=None)
    assert res.iterations == 15 and not res.converged and res.stop_reason == "max_iter"
    assert len(res.h2_error_history) == len(res.shift_change_history) == 15
    assert res.h2_error == pytest.approx(min(res.h2_error_history), rel=1e-8)
    assert res.h2_error == res.h2_error_history[res.best_iteration - 1]
    # the reported error is that of the returned model
    e = norms.h2_error(system, (res.A, res.B, res.C), full)
    assert e.relative == pytest.approx(res.h2_error, rel=1e-10)
    info = res.info()
    assert info["converged"] is False and len(info["shifts_real"]) == 4


def test_stagnation_stop(chain):
    """Stopping for stagnation is reported as such, never as convergence."""
    system, full = chain
    res = irka(system, 4, full=full, tol=1e-14, max_iter=80, patience=3)
    assert res.stop_reason == "stagnated" and not res.converged and res.iterations < 80
    hist = res.h2_error_history
    best_before = min(hist[: res.iterations - 3])
    assert min(hist[-3:]) >= best_before * (1 - 1e-4)


def test_error_decreases_with_order(chain):
    system, full = chain
    errs = [irka(system, r, full=full, tol=1e-8).h2_error for r in (2, 4, 6, 8, 10)]
    assert all(a > b for a, b in zip(errs, errs[1:]))
    # far better than modal truncation of the same order
    from test_norms import dense_error_sum
    from softtrack_cli.reduction.irka import modal_basis
    from softtrack_cli.reduction.projection import project_backward_euler, reduced_outputs

    mod = system.model
    A, B = dense_AB(mod)
    C = mod.output_matrix("all").toarray()
    _, Phi = lowest_modes(mod.K, mod.M, 4)
    V = modal_basis(Phi)
    Am, Bm, _ = project_backward_euler(mod, V, V)
    modal = dense_error_sum(A, B, C, Am, Bm, reduced_outputs(mod, V, "all")) / full.h2_norm
    assert errs[3] < 0.5 * modal


def decoupled_model() -> DescriptorModel:
    """Three decoupled chains: (1) driven and observed (2 DOFs), (2) driven, unobserved
    (3 DOFs), (3) observed, not driven (2 DOFs). The transfer function has order 4."""
    blocks = []
    rng = np.random.default_rng(5)
    for size in (2, 3, 2):
        k = 100 + 400 * rng.random(size)
        K = np.diag(k + np.r_[k[1:], 0]) - np.diag(k[1:], 1) - np.diag(k[1:], -1)
        Mm = np.diag(0.05 + 0.05 * rng.random(size))
        blocks.append((Mm, K))
    M = sla.block_diag(*[b[0] for b in blocks])
    K = sla.block_diag(*[b[1] for b in blocks])
    D = 0.7 * M + 3e-3 * K
    n = M.shape[0]
    H = np.zeros((2, n))
    H[0, 0], H[1, 1] = 1.0, 1.0  # block 1
    H[0, 2], H[1, 4] = 1.0, -0.7  # block 2
    C = np.zeros((3, n))
    C[0, 1], C[1, 0] = 1.0, 1.0  # block 1
    C[2, 5], C[1, 6] = 1.0, 0.5  # block 3
    return DescriptorModel(M=sp.csr_matrix(M), K=sp.csr_matrix(K), D=sp.csr_matrix(D), H=sp.csr_matrix(H),
                           C_m=sp.csr_matrix(C), C_t=sp.csr_matrix(C[:1]), h=0.04)


@pytest.mark.parametrize("start", ["modal", "poor"])
def test_exactly_low_order_model_is_reduced_exactly(start):
    model = decoupled_model()
    system = DiscreteSystem(model)
    full = norms.impulse_response(system)
    init = None
    if start == "poor":
        init = (np.diag([0.9, 0.5, -0.3, 0.1]), np.ones((4, 2)), np.ones((3, 4)))
    res = irka(system, 4, full=full, init=init, tol=1e-10, max_iter=50, patience=None)
    assert res.h2_error < 1e-7
    # the reduced poles are the backward-Euler poles of block 1
    A, _ = dense_AB(model)
    sub = np.r_[0, 1, 7, 8]
    block_poles = np.sort_complex(np.linalg.eigvals(A[np.ix_(sub, sub)]))
    assert np.allclose(np.sort_complex(np.linalg.eigvals(res.A)), block_poles, atol=1e-8)


@pytest.mark.parametrize("r", [5, 6])
def test_order_above_the_mcmillan_degree_is_refused(r):
    """The decoupled model has order 4: asking for more gives dependent bases, refused with
    a NumericalError rather than a spurious model."""
    from softtrack_cli.errors import NumericalError

    system = DiscreteSystem(decoupled_model())
    with pytest.raises(NumericalError):
        irka(system, r)


def test_init_from_reduced_model(chain):
    system, full = chain
    first = irka(system, 6, full=full, tol=1e-10, max_iter=80, patience=None)
    rm = make_reduced_model(system, first.V, first.W, "irka", design="backward-euler", coordinates="balanced")
    again = irka(system, 6, full=full, init=rm, tol=1e-8, max_iter=5)
    assert again.converged and again.iterations <= 2
    assert again.h2_error == pytest.approx(first.h2_error, rel=1e-6)


def test_odd_order_and_bad_orders(chain):
    system, full = chain
    res = irka(system, 3, full=full, max_iter=30)
    assert res.A.shape == (3, 3) and np.isfinite(res.h2_error)
    with pytest.raises(InputError):
        irka(system, 0, full=full)
    with pytest.raises(InputError):
        irka(system, 4, full=full, init=(np.eye(2) * 0.5, np.ones((2, 2)), np.ones((4, 2))))


# -- the order criterion (reduction/order.py) -------------------------------------------
from softtrack_cli.reduction.order import missing_modes, select_order, structural_modes  # noqa: E402


def modal_reducer(system):
    from softtrack_cli.reduction.irka import modal_basis

    def reduce(r):
        _, Phi = lowest_modes(system.model.K, system.model.M, r // 2)
        V = modal_basis(Phi)
        return make_reduced_model(system, V, V, "modal", design="backward-euler", coordinates="as-is")

    return reduce


def test_structural_modes_rayleigh_damping(chain):
    system, _ = chain
    cutoff = 1.5 * 0.5 / system.model.h
    modes, required = structural_modes(system, cutoff, damping_threshold=0.1)
    K, M = system.model.K.toarray(), system.model.M.toarray()
    w = np.sqrt(sla.eigh(K, M, eigvals_only=True))
    w = w[w <= 2 * np.pi * cutoff]
    assert np.allclose([md.frequency_hz for md in modes], w / (2 * np.pi), rtol=1e-9)
    zeta = 0.8 / (2 * w) + 2e-3 * w / 2  # chain_model's Rayleigh coefficients
    assert np.allclose([md.damping_ratio for md in modes], zeta, rtol=1e-8)
    assert [md for md in modes if md.damping_ratio < 0.1 and md.visible] == required
    assert 0 < len(required) < len(modes)  # the threshold matters on this model


def test_order_criterion_needs_every_required_mode(chain):
    """Modal truncation contains exactly its modes: with loose H2/DC tolerances the chosen
    order is twice the number of required modes (they are the lowest ones here)."""
    system, full = chain
    sel = select_order(system, [2, 4, 6, 8, 10, 12, 14, 16, 18], modal_reducer(system), h2_tol=1.0, dc_rtol=1.0,
                       damping_threshold=0.1, full=full)
    n_req = len(sel.required_modes)
    assert sel.order == 2 * n_req
    for row in sel.table:
        assert (len(row.missing_modes_hz) == 0) == (row.r >= 2 * n_req)
    # a reduced model that lacks the modes: missing_modes names them
    rm = modal_reducer(system)(2)
    miss = missing_modes(rm, sel.required_modes)
    assert [md.frequency_hz for md in miss] == [md.frequency_hz for md in sel.required_modes[1:]]


def test_order_criterion_dc_and_h2(chain):
    """DC deviations and H2 errors in the table are those of the reduced models, and the
    chosen order is the smallest meeting all three criteria."""
    system, full = chain
    mod = system.model

    def reducer(r):
        res = irka(system, r, full=full, max_iter=40)
        return make_reduced_model(system, res.V, res.W, "irka", design="backward-euler", coordinates="as-is")

    sel = select_order(system, [2, 4, 6, 8], reducer, h2_tol=0.05, dc_rtol=0.02, damping_threshold=1e-9, full=full)
    assert sel.required_modes == ()  # no mode below ζ = 1e-9: only DC and H2 decide
    A, B = dense_AB(mod)
    C = mod.output_matrix("all").toarray()
    sv_full = np.linalg.svd(C @ np.linalg.solve(np.eye(mod.nx) - A, B), compute_uv=False)
    assert np.allclose(sel.dc_singular_values, sv_full, rtol=1e-9)
    for row in sel.table:
        rm = reducer(row.r)
        Cr = reduced_outputs(mod, rm.V, "all")
        sv = np.linalg.svd(Cr @ np.linalg.solve(np.eye(row.r) - rm.A, rm.B), compute_uv=False)
        assert row.dc_max_rel_deviation == pytest.approx(np.max(np.abs(sv - sv_full) / sv_full), rel=1e-6)
        assert row.passes == (row.h2_error <= 0.05 and row.dc_max_rel_deviation <= 0.02)
    passing = [row.r for row in sel.table if row.passes]
    assert passing and sel.order == passing[0]
    assert any(not row.passes for row in sel.table)


@pytest.mark.slow
def test_trunk_reproduction():
    """Default trunk (bench/bench_reduce.py, measured 2026-12): IRKA r = 8 is below 0.5 % H2
    error with the full DC gain; r = 6 loses the fourth DC singular value (method.md §3); the
    order criterion needs r = 16 for the two 14 Hz bending modes below 1.5x Nyquist."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from bench_reduce import trunk_system

    system, _ = trunk_system()
    full = norms.impulse_response(system)
    cache = {}

    def reducer(r):
        cache[r] = cache.get(r) or irka(system, r, full=full)
        return make_reduced_model(system, cache[r].V, cache[r].W, "irka", design="backward-euler",
                                  coordinates="as-is")

    sel = select_order(system, [6, 8, 16], reducer, full=full)
    rows = {row.r: row for row in sel.table}
    assert rows[8].h2_error < 0.005 and rows[8].dc_max_rel_deviation < 0.01
    assert rows[6].dc_max_rel_deviation > 0.5
    assert rows[8].missing_modes_hz and not rows[16].missing_modes_hz
    assert sel.order == 16
