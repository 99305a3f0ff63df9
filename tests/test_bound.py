"""Stage ``bound``: the residual (7), its split (4)–(6), η, sampling and the tip workspace."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.bound.residual import (
    complement_basis,
    modelling_error_bound,
    project_states,
    residual_sequence,
    simulate_projected,
    split_residual,
)
from softtrack_cli.bound.sampling import (
    ParameterError,
    TensionBox,
    box_corners,
    chirps,
    corner_steps,
    random_holds,
    workspace_inputs,
)
from softtrack_cli.bound.workspace import marker_rows, static_output_gain, tip_workspace
from softtrack_cli.errors import ConfigError, DesignImpossibleError
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction.types import ReducedModel
from softtrack_cli.model.plant import AccuratePlant

H_STEP = 0.04


def chain(n: int = 10, m: int = 2, a_M: float = 1.0, a_K: float = 1e-3, seed: int = 0):
    """Fixed-free chain of n masses (kg) and springs (N/m), Rayleigh damping, m 'cables'.

    Outputs on q: ``tip.x/.y/.z`` (three different combinations near the free end) and the
    cable shortenings ``H q``; tracked: ``tip.x``.
    """
    rng = np.random.default_rng(seed)
    mass = 0.02 + 0.02 * rng.random(n)
    k = 300.0 + 300.0 * rng.random(n)
    K = sp.diags([k + np.r_[k[1:], 0.0], -k[1:], -k[1:]], [0, 1, -1], format="csr")
    M = sp.diags(mass, format="csr")
    D = (a_M * M + a_K * K).tocsr()
    H = np.zeros((m, n))
    for i in range(m):
        j = (i + 1) * n // (m + 1)
        H[i, j] = 1.0
        H[i, (j + 3) % n] -= 0.7
    tip = np.zeros((3, n))
    tip[0, -1] = 1.0
    tip[1, -2], tip[1, -1] = 0.5, 0.5
    tip[2, -3] = 1.0
    C_m = sp.csr_matrix(np.vstack([tip, H]))
    C_t = sp.csr_matrix(tip[:1])
    names = ("tip.x", "tip.y", "tip.z") + tuple(f"cable{i}" for i in range(m))
    model = DescriptorModel(M=M, K=K, D=D, H=sp.csr_matrix(H), C_m=C_m, C_t=C_t, h=H_STEP)
    return model, names


def dense_AB(model: DescriptorModel):
    E = model.E().toarray()
    return np.linalg.solve(E, model.F().toarray()), np.linalg.solve(E, model.G().toarray())


def reduced_from_bases(model, V, W, A, B, design="backward-euler", method="test") -> ReducedModel:
    """ReducedModel with A_r = WᵀAV, B_r = WᵀB (3) built densely."""
    Cx_m = model.output_matrix("measured").toarray()
    Cx_t = model.output_matrix("tracked").toarray()
    return ReducedModel(A=W.T @ A @ V, B=W.T @ B, C_m=Cx_m @ V, C_t=Cx_t @ V, V=V, W=W, h=model.h,
                        method=method, design=design)


def modal_bases(model, n_modes: int):
    """M-orthonormal lowest modes Φ; V = diag(Φ, Φ), W = diag(MΦ, MΦ) (x_r = (ΦᵀMv, ΦᵀMq))."""
    w2, Phi = sla.eigh(model.K.toarray(), model.M.toarray())
    Phi = Phi[:, :n_modes]
    MPhi = model.M @ Phi
    Z = np.zeros_like(Phi)
    V = np.block([[Phi, Z], [Z, Phi]])
    W = np.block([[MPhi, Z], [Z, MPhi]])
    return V, W, np.sqrt(w2[:n_modes])


@pytest.fixture(scope="module")
def box2():
    return TensionBox(tension_min=[0.0, 0.0], tension_max=[2.0, 1.5], pretension=[0.5, 0.3])


@pytest.fixture(scope="module")
def sweep(box2):
    return workspace_inputs(box2, H_STEP, 1.2, n_random=4, hold_time=0.2, n_chirp=3, seed=11)


# -- the residual (7) ------------------------------------------------------------------
def test_no_reduction_gives_zero_residual(box2, sweep):
    """W_r = V_r = I: ρ_k = x_{k+1} − A x_k − B u_k vanishes to rounding, so η = 0."""
    model, _ = chain()
    A, B = dense_AB(model)
    I = np.eye(model.nx)
    red = reduced_from_bases(model, I, I, A, B)
    system = DiscreteSystem(model, backend="splu")
    states = system.simulate(np.zeros((model.nx, sweep.k)), sweep.inputs)
    proj = project_states(states, sweep.inputs, red, model.C_m, model.C_t)
    bound = modelling_error_bound(proj, red)
    scale = bound.max_reduced_state_norm
    assert scale > 0
    assert bound.residual_max <= 1e-12 * scale
    assert bound.eta <= 1e-12 * scale
    assert bound.measured_error_abs <= 1e-14 * bound.measured_max
    assert bound.max_state_norm == pytest.approx(scale, rel=1e-14)  # W = I: x_r = x


def test_residual_is_the_neglected_coupling(sweep):
    """ρ from trajectories equals W_rᵀ A V̄_r x̄_r built densely (3), and the split (4) is exact."""
    model, _ = chain()
    A, B = dense_AB(model)
    rng = np.random.default_rng(5)
    r = 6
    V = np.linalg.qr(rng.standard_normal((model.nx, r)))[0]
    W0 = rng.standard_normal((model.nx, r))
    W = W0 @ np.linalg.inv(V.T @ W0)  # Wᵀ V = I (oblique projection)
    assert np.allclose(W.T @ V, np.eye(r), atol=1e-12)
    red = reduced_from_bases(model, V, W, A, B)
    # complement: V̄ with Wᵀ V̄ = 0, and W̄ from [V V̄]⁻¹ so that x = V x_r + V̄ x̄_r
    Vbar = sla.null_space(W.T)
    Wbar = np.linalg.inv(np.hstack([V, Vbar]))[r:].T
    system = DiscreteSystem(model, backend="splu")
    states = system.simulate(np.zeros((model.nx, sweep.k)), sweep.inputs)
    proj = project_states(states, sweep.inputs, red, model.C_m, model.C_t)
    rho = residual_sequence(proj.reduced_states, sweep.inputs, red.A, red.B)
    xbar = np.einsum("ij,tjk->tik", Wbar.T, states[:-1])
    rho_dense = np.einsum("ij,tjk->tik", W.T @ A @ Vbar, xbar)
    assert np.abs(rho).max() > 1e-3 * np.abs(proj.reduced_states).max()  # a real error
    assert np.abs(rho - rho_dense).max() <= 1e-10 * np.abs(rho).max()
    Bp, sv = complement_basis(red.B)
    assert np.allclose(Bp.T @ Bp, np.eye(r - model.m), atol=1e-13)
    assert np.abs(Bp.T @ red.B).max() <= 1e-13 * sv[0]
    d_u, eps = split_residual(rho, red.B, Bp)
    recon = np.einsum("ij,tjk->tik", red.B, d_u) + np.einsum("ij,tjk->tik", Bp, eps)
    assert np.abs(recon - rho).max() <= 1e-12 * np.abs(rho).max()
    # d_u is the least-squares coefficient: B_rᵀ(ρ − B_r d_u) = 0
    lsq = np.linalg.lstsq(red.B, rho.transpose(1, 0, 2).reshape(r, -1), rcond=None)[0]
    assert np.allclose(d_u.transpose(1, 0, 2).reshape(model.m, -1), lsq, rtol=1e-10, atol=1e-14)
    bound = modelling_error_bound(proj, red)
    assert bound.eta == pytest.approx(np.linalg.norm(eps, axis=1).max(), rel=1e-14)
    assert bound.d_u_max == pytest.approx(np.abs(d_u).max(axis=(0, 2)), rel=1e-14)
    # ‖ε‖ does not depend on the orthonormal complement chosen
    Qrot = np.linalg.qr(rng.standard_normal((r - model.m,) * 2))[0]
    eps2 = split_residual(rho, red.B, Bp @ Qrot)[1]
    assert np.allclose(np.linalg.norm(eps2, axis=1), np.linalg.norm(eps, axis=1), rtol=1e-12)


def test_invariant_subspace_gives_zero_eta_but_not_zero_output_error(sweep):
    """Modal truncation of a Rayleigh-damped model spans an invariant subspace of A: ε ≡ 0
    (method.md §4), while the outputs still miss the neglected modes."""
    model, _ = chain()
    A, B = dense_AB(model)
    V, W, _ = modal_bases(model, 3)  # r = 6 ≥ 2m
    assert np.allclose(A @ V, V @ (W.T @ A @ V), atol=1e-12)  # invariant
    red = reduced_from_bases(model, V, W, A, B)
    system = DiscreteSystem(model, backend="splu")
    proj = simulate_projected(system, sweep.inputs, red, model.C_m, model.C_t)
    bound = modelling_error_bound(proj, red)
    assert bound.eta <= 1e-12 * bound.max_reduced_state_norm
    assert bound.residual_max <= 1e-12 * bound.max_reduced_state_norm
    assert bound.measured_error_rel > 1e-3  # η = 0 says nothing about the outputs
    assert bound.tracked_error_rel > 1e-3


def test_accurate_plant_with_zoh_modal_model_eta_is_integration_error(box2):
    """On the accurate plant, the exact-ZOH modal model misses only the integration error:
    η > 0 and it falls ~4× when the substeps double (2nd order, method.md §8)."""
    model, _ = chain()
    V, W, omega = modal_bases(model, 3)
    Phi = V[: model.n, :3]
    zeta_d = model.D.toarray() @ Phi  # D φ = (a_M + a_K ω²) M φ
    d = np.einsum("ij,ij->j", Phi, zeta_d)
    r = 6
    Ac = np.block([[-np.diag(d), -np.diag(omega**2)], [np.eye(3), np.zeros((3, 3))]])
    Bc = np.vstack([Phi.T @ model.H.toarray().T, np.zeros((3, model.m))])
    E = sla.expm(np.block([[Ac, Bc], [np.zeros((model.m, r + model.m))]]) * H_STEP)
    Cm = model.output_matrix("measured").toarray() @ V
    Ct = model.output_matrix("tracked").toarray() @ V
    red = ReducedModel(A=E[:r, :r], B=E[:r, r:], C_m=Cm, C_t=Ct, V=V, W=W, h=H_STEP, method="modal",
                       design="zoh", A_cont=Ac, B_cont=Bc)
    U = random_holds(box2, H_STEP, 1.0, 3, 0.12, seed=2)
    etas = []
    for sub in (8, 16):
        plant = AccuratePlant(model.M, model.D, model.K, model.H, H_STEP, substeps=sub, backend="splu")
        bound = modelling_error_bound(simulate_projected(plant, U, red, model.C_m, model.C_t), red)
        etas.append(bound.eta / bound.max_reduced_state_norm)
    assert etas[0] > 1e-8
    assert 3.0 < etas[0] / etas[1] < 5.0, etas


def test_design_impossible_when_no_complement_or_rank_lost():
    model, _ = chain(m=3)
    A, B = dense_AB(model)
    V, W, _ = modal_bases(model, 1)  # r = 2 ≤ m = 3
    with pytest.raises(DesignImpossibleError, match="r > m"):
        complement_basis(W.T @ B)
    V, W, _ = modal_bases(model, 2)  # r = 4 > m = 3 but rank B_r ≤ r/2 = 2 (B_r = [b; hb])
    with pytest.raises(DesignImpossibleError, match="loses rank") as err:
        complement_basis(W.T @ B)
    assert "singular values" in str(err.value) and "2m = 6" in str(err.value)
    Bp, sv = complement_basis(W.T @ B[:, :2])  # two of the cables: full rank, r − m = 2
    assert Bp.shape == (4, 2) and sv.size == 2


# -- memory: batches and streaming -----------------------------------------------------
def test_batches_and_streaming_match_stored_trajectories(sweep):
    model, _ = chain()
    A, B = dense_AB(model)
    V, W, _ = modal_bases(model, 3)
    red = reduced_from_bases(model, V, W, A, B)
    plant = AccuratePlant(model.M, model.D, model.K, model.H, H_STEP, backend="splu")
    stored = project_states(plant.simulate(np.zeros(model.nx), sweep.inputs), sweep.inputs, red,
                            model.C_m, model.C_t)
    streamed = simulate_projected(plant, sweep.inputs, red, model.C_m, model.C_t, method="direct", batch_size=5)
    assert np.allclose(streamed.reduced_states, stored.reduced_states, rtol=1e-12, atol=1e-16)
    assert np.allclose(streamed.measured, stored.measured, rtol=1e-12, atol=1e-16)
    system = DiscreteSystem(model, backend="splu")  # the design model streams too (iterate)
    a = simulate_projected(system, sweep.inputs, red, model.C_m, model.C_t, method="direct", batch_size=4)
    b = project_states(system.simulate(np.zeros((model.nx, sweep.k)), sweep.inputs), sweep.inputs, red,
                       model.C_m, model.C_t)
    assert np.allclose(a.reduced_states, b.reduced_states, rtol=1e-12, atol=1e-16)
    assert np.allclose(a.state_norm, b.state_norm, rtol=1e-12)


@pytest.mark.parametrize("which", ["plant", "design"])
def test_impulse_convolution_equals_direct_simulation(sweep, which):
    """From rest, x_t = Σ_j X_{t−1−j} u_j with the m-column impulse response: the same x_r,
    outputs and ‖x_t‖ as simulating the k trajectories (to rounding)."""
    model, _ = chain()
    A, B = dense_AB(model)
    V, W, _ = modal_bases(model, 3)
    red = reduced_from_bases(model, V, W, A, B)
    if which == "plant":
        sim = AccuratePlant(model.M, model.D, model.K, model.H, H_STEP, backend="splu")
    else:
        sim = DiscreteSystem(model, backend="splu")
    direct = simulate_projected(sim, sweep.inputs, red, model.C_m, model.C_t, method="direct")
    conv = simulate_projected(sim, sweep.inputs, red, model.C_m, model.C_t, method="impulse")
    for name in ("reduced_states", "measured", "tracked", "state_norm"):
        a, b = getattr(direct, name), getattr(conv, name)
        assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max(), name
    ba, bb = modelling_error_bound(direct, red), modelling_error_bound(conv, red)
    assert bb.eta == pytest.approx(ba.eta, rel=1e-8)
    assert bb.max_state_norm == pytest.approx(ba.max_state_norm, rel=1e-10)
    with pytest.raises(ParameterError) as err:
        simulate_projected(sim, sweep.inputs, red, model.C_m, model.C_t, method="impulse", x0=np.ones(model.nx))
    assert err.value.parameter == "method"


def test_level_series_and_statistics(sweep):
    model, _ = chain()
    A, B = dense_AB(model)
    rng = np.random.default_rng(1)
    V = np.linalg.qr(rng.standard_normal((model.nx, 6)))[0]
    red = reduced_from_bases(model, V, V, A, B)
    proj = simulate_projected(DiscreteSystem(model, backend="splu"), sweep.inputs, red, model.C_m, model.C_t)
    bound = modelling_error_bound(proj, red, max_series_points=7)
    xr2 = (proj.reduced_states**2).sum(axis=1)
    assert bound.workspace_level == xr2.max()  # c = max ‖x_r‖² exactly (margin 1)
    assert bound.series_decimation == -(-proj.n_steps // 7)
    assert bound.eps_norm_series.shape == (-(-proj.n_steps // bound.series_decimation), sweep.k)
    assert bound.eps_norm_series.max() == bound.eta  # max-pooling keeps the peak
    t, j = bound.eta_location
    assert bound.series_time[1] == pytest.approx(bound.series_decimation * H_STEP)
    rho = residual_sequence(proj.reduced_states, proj.inputs, red.A, red.B)
    d_u, eps = split_residual(rho, red.B, bound.complement)
    assert np.linalg.norm(eps[t, :, j]) == pytest.approx(bound.eta, rel=1e-14)
    assert bound.d_u_variation_max == pytest.approx(np.abs(np.diff(d_u, axis=0)).max(axis=(0, 2)))
    assert bound.d_u_rms == pytest.approx(np.sqrt((d_u**2).mean(axis=(0, 2))))
    half = modelling_error_bound(proj, red, level_margin=0.5)
    assert half.workspace_level == pytest.approx(0.5 * bound.workspace_level)
    with pytest.raises(ParameterError) as err:
        modelling_error_bound(proj, red, level_margin=1.5)
    assert err.value.parameter == "level_margin"


# -- sampling --------------------------------------------------------------------------
def test_sampling_respects_the_tension_box(box2):
    ex = workspace_inputs(box2, H_STEP, 2.0, n_random=6, hold_time=0.3, n_chirp=4, seed=3)
    U = ex.inputs
    assert U.shape == (50, 2, 4 + 6 + 4) and ex.kinds.count("corner") == 4
    lam = U + box2.pretension[None, :, None]
    assert np.all(lam >= box2.tension_min[None, :, None]) and np.all(lam <= box2.tension_max[None, :, None])
    assert box2.contains(U) and not box2.contains(U + 2.0)
    # the corners are reached exactly, from rest, then released
    corners = U[0, :, :4].T + box2.pretension
    expected = {(a, b) for a in (0.0, 2.0) for b in (0.0, 1.5)}
    assert {tuple(c) for c in corners} == expected
    assert np.all(U[-1, :, :4] == 0.0)
    # the chirps start at rest and then span (nearly) the whole box
    ch = lam[:, :, ex.kinds.index("chirp"):]
    assert np.allclose(ch[0], box2.pretension[:, None])
    span = (ch.max(axis=(0, 2)) - ch.min(axis=(0, 2))) / (box2.tension_max - box2.tension_min)
    assert np.all(span > 0.95)
    # random holds are piecewise constant over hold_time = 0.3 s (7.5 → 8 steps)
    rnd = U[:, :, ex.kinds.index("random")]
    assert np.all(rnd[:8] == rnd[0]) and np.any(rnd[8] != rnd[0])


def test_corner_subset_for_many_cables():
    box = TensionBox(tension_min=0.0, tension_max=[1.0] * 8, pretension=0.2)
    c = box_corners(box, max_corners=20, seed=4)
    assert c.shape == (20, 8) and len({tuple(r) for r in c}) == 20
    lam = c + box.pretension
    assert np.all((lam == 0.0) | (lam == 1.0))
    assert np.all(lam[0] == 0.0) and np.all(lam[1] == 1.0)
    assert np.array_equal(lam[2:10], np.eye(8))  # each cable alone high
    assert box_corners(TensionBox(0.0, [1.0] * 3, 0.0)).shape == (8, 3)  # all 2^m when few


def test_fixed_seed_gives_the_same_eta_bit_for_bit(box2):
    model, _ = chain()
    A, B = dense_AB(model)
    V, W, _ = modal_bases(model, 3)
    red = reduced_from_bases(model, V, W, A, B)
    plant = AccuratePlant(model.M, model.D, model.K, model.H, H_STEP, backend="splu")
    etas, inputs = [], []
    for _ in range(2):
        ex = workspace_inputs(box2, H_STEP, 0.8, n_random=3, hold_time=0.1, n_chirp=2, seed=42)
        inputs.append(ex.inputs)
        etas.append(modelling_error_bound(simulate_projected(plant, ex.inputs, red, model.C_m, model.C_t), red).eta)
    assert np.array_equal(inputs[0], inputs[1])
    assert etas[0] == etas[1] and etas[0] > 0
    other = workspace_inputs(box2, H_STEP, 0.8, n_random=3, hold_time=0.1, n_chirp=2, seed=43).inputs
    assert not np.array_equal(other, inputs[0])
    # changing one kind's count leaves the other kinds' streams unchanged
    more = workspace_inputs(box2, H_STEP, 0.8, n_random=5, hold_time=0.1, n_chirp=2, seed=42)
    assert np.array_equal(more.inputs[:, :, -2:], inputs[0][:, :, -2:])


@pytest.mark.parametrize(
    "call, parameter",
    [
        (lambda: TensionBox([0.0, 0.0], [1.0, -1.0], [0.0, 0.0]), "tension_max"),
        (lambda: TensionBox([0.0], [1.0], [1.5]), "pretension"),
        (lambda: TensionBox([-1.0], [1.0], [0.0]), "tension_min"),
        (lambda: TensionBox([0.0, 0.0], [1.0, 1.0, 1.0], 0.0), "tension_min"),
        (lambda: workspace_inputs(TensionBox(0.0, 1.0, 0.5), H_STEP, 0.0), "duration"),
        (lambda: workspace_inputs(TensionBox(0.0, 1.0, 0.5), H_STEP, 0.01), "duration"),
        (lambda: workspace_inputs(TensionBox(0.0, 1.0, 0.5), H_STEP, 1.0, corners=False, n_random=0, n_chirp=0), "n_random"),
        (lambda: workspace_inputs(TensionBox(0.0, 1.0, 0.5), H_STEP, 1.0, n_random=-1), "n_random"),
        (lambda: workspace_inputs(TensionBox(0.0, 1.0, 0.5), H_STEP, 1.0, seed=-3), "seed"),
        (lambda: random_holds(TensionBox(0.0, 1.0, 0.5), H_STEP, 1.0, 0, 0.2), "n_trajectories"),
        (lambda: random_holds(TensionBox(0.0, 1.0, 0.5), H_STEP, 1.0, 2, 0.01), "hold_time"),
        (lambda: chirps(TensionBox(0.0, 1.0, 0.5), H_STEP, 1.0, 2, f_max=20.0), "f_max"),
        (lambda: chirps(TensionBox(0.0, 1.0, 0.5), H_STEP, 1.0, 2, f_min=0.0), "f_min"),
        (lambda: corner_steps(TensionBox(0.0, 1.0, 0.5), 0.0, 1.0), "h"),
        (lambda: box_corners(TensionBox(0.0, 1.0, 0.5), max_corners=1), "max_corners"),
    ],
)
def test_bad_sampling_parameters_name_the_parameter(call, parameter):
    with pytest.raises(ParameterError) as err:
        call()
    assert err.value.parameter == parameter
    assert str(err.value).startswith(parameter + ":")
    # an input error (exit 2) that names the library's parameter, not a config key: the stage
    # maps it to one (test_cli.py::test_a_numerics_parameter_error_names_its_config_key)
    assert err.value.exit_code == 2 and not isinstance(err.value, ConfigError) and " -> " not in str(err.value)


# -- the tip workspace -----------------------------------------------------------------
def test_tip_workspace(box2, sweep):
    model, names = chain()
    K, H = model.K, model.H
    G = static_output_gain(K, H, model.C_m, backend="splu")
    assert np.allclose(G, model.C_m.toarray() @ np.linalg.solve(K.toarray(), H.toarray().T), rtol=1e-12)
    plant = AccuratePlant(model.M, model.D, model.K, model.H, H_STEP, backend="splu")
    A, B = dense_AB(model)
    V, W, _ = modal_bases(model, 3)
    red = reduced_from_bases(model, V, W, A, B)
    proj = simulate_projected(plant, sweep.inputs, red, model.C_m, model.C_t)
    ws = tip_workspace(K, H, model.C_m, names, sweep.inputs, body_length=0.05,
                       trajectory_outputs=proj.measured, box=box2)
    rows = marker_rows(names, "tip")
    assert list(rows) == [0, 1, 2]
    distinct = np.unique(sweep.inputs.transpose(0, 2, 1).reshape(-1, 2), axis=0)
    static = distinct @ G[rows].T
    assert ws.n_static == distinct.shape[0]
    assert ws.static_radius == pytest.approx(np.linalg.norm(static, axis=1).max())
    # the sweep contains every corner, where the static radius is attained
    assert ws.corner_radius == pytest.approx(ws.static_radius, rel=1e-12)
    assert np.allclose(ws.static_extent_cm, 100 * (static.max(0) - static.min(0)))
    dyn = proj.measured[:, rows, :]
    assert ws.trajectory_radius == pytest.approx(np.linalg.norm(dyn, axis=1).max())
    assert ws.radius == max(ws.static_radius, ws.trajectory_radius)
    assert ws.radius_fraction == pytest.approx(ws.radius / 0.05)
    # a light-damped step overshoots its static value: the dynamic cloud is larger
    assert ws.trajectory_radius > ws.static_radius
    with pytest.raises(ParameterError) as err:
        tip_workspace(K, H, model.C_m, names, sweep.inputs, body_length=0.05, marker="nose")
    assert err.value.parameter == "marker" and "tip" in str(err.value)
    with pytest.raises(ParameterError) as err:
        tip_workspace(K, H, model.C_m, names, sweep.inputs, body_length=0.0)
    assert err.value.parameter == "body_length"
