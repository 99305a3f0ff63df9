"""POD from snapshot simulations (method.md §3): exact reproduction of the training
trajectories, optimality of the modes in the energy inner product, stability of the energy
Galerkin model."""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import DesignImpossibleError, ParameterError
from softtrack_cli.model.descriptor import DiscreteSystem
from softtrack_cli.reduction import pod

from test_bt import dense_abc, msd_model


@pytest.fixture(params=["exact", "paper-eq55"])
def system(request) -> DiscreteSystem:
    return DiscreteSystem(msd_model(n=20, m=2, scheme=request.param, seed=4), backend="splu")


def _theta_dense(system, inner_product):
    T = pod.inner_product_matrix(system, inner_product)
    return np.eye(system.nx) if T is None else T.toarray()


def test_snapshot_inputs_are_steps_and_held_random_levels():
    u = pod.snapshot_inputs(3, 12, n_random=2, hold_steps=4, amplitude=[1.0, 2.0, 0.5], seed=7)
    assert u.shape == (12, 3, 5)
    for i, a in enumerate([1.0, 2.0, 0.5]):  # step runs: cable i alone at its amplitude
        expected = np.zeros((12, 3))
        expected[:, i] = a
        assert np.array_equal(u[:, :, i], expected)
    rnd = u[:, :, 3:]
    assert np.all(np.abs(rnd) <= np.array([1.0, 2.0, 0.5])[None, :, None])
    for start in range(0, 12, 4):  # constant over each hold
        assert np.all(rnd[start : start + 4] == rnd[start])
    assert not np.all(rnd[0] == rnd[4])
    assert np.array_equal(u, pod.snapshot_inputs(3, 12, n_random=2, hold_steps=4, amplitude=[1.0, 2.0, 0.5], seed=7))
    assert not np.array_equal(u, pod.snapshot_inputs(3, 12, n_random=2, hold_steps=4, amplitude=[1.0, 2.0, 0.5], seed=8))
    with pytest.raises(ParameterError):
        pod.snapshot_inputs(2, 0)


@pytest.mark.parametrize("inner_product", ["energy", "euclidean"])
@pytest.mark.parametrize("projection", ["state", "descriptor"])
def test_pod_with_every_snapshot_reproduces_its_training_trajectory(system, inner_product, projection):
    inputs = pod.snapshot_inputs(system.m, 5, n_random=2, hold_steps=2, amplitude=0.7, seed=1)
    states = system.simulate(np.zeros((system.nx, inputs.shape[2])), inputs)
    b = pod.pod_bases(system, None, inputs=inputs, inner_product=inner_product, projection=projection)
    r = b.V.shape[1]
    assert r == b.info["snapshot_rank"] < system.nx  # a genuine reduction
    from softtrack_cli.reduction.projection import make_reduced_model

    rm = make_reduced_model(system, b.V, b.W, "pod", design="backward-euler", coordinates="as-is")
    assert np.allclose(rm.W.T @ rm.V, np.eye(r), atol=1e-9)
    scale = np.abs(states).max()
    reduced_scale = np.abs(np.einsum("ir,tik->trk", rm.W, states)).max()
    for run in range(inputs.shape[2]):
        xr = rm.W.T @ states[0, :, run]
        for t in range(inputs.shape[0]):
            xr = rm.A @ xr + rm.B @ inputs[t, :, run]
            assert np.abs(rm.V @ xr - states[t + 1, :, run]).max() <= 1e-9 * scale
            assert np.abs(xr - rm.W.T @ states[t + 1, :, run]).max() <= 1e-9 * reduced_scale


@pytest.mark.parametrize("inner_product", ["energy", "euclidean"])
def test_pod_modes_are_optimal_in_their_inner_product(system, inner_product):
    """VᵀΘV = I; the Θ-projection error of the snapshots at order r is Σ_{i>r} σ_i²
    (Eckart–Young); σ² are the eigenvalues of the snapshot Gram matrix XᵀΘX."""
    X = pod.collect_snapshots(system, pod.snapshot_inputs(system.m, 30, n_random=2, seed=2))
    Th = _theta_dense(system, inner_product)
    modes, sig = pod.pod_modes(X, pod.inner_product_matrix(system, inner_product))
    assert np.allclose(modes.T @ Th @ modes, np.eye(modes.shape[1]), atol=1e-8)
    gram = np.sort(np.linalg.eigvalsh(X.T @ Th @ X))[::-1]
    assert np.allclose(sig[:6] ** 2, gram[:6], rtol=1e-8)
    total = np.trace(X.T @ Th @ X)
    for r in (1, 3, 6, 10):
        V = modes[:, :r]
        E = X - V @ (V.T @ Th @ X)
        err = np.trace(E.T @ Th @ E)
        assert err == pytest.approx(np.sum(sig[r:] ** 2), rel=1e-6, abs=1e-12 * total)
    energy = np.cumsum(sig**2) / np.sum(sig**2)
    b = pod.pod_bases(system, 4, snapshots=X, inner_product=inner_product)
    assert b.info["energy_captured_at_order"] == pytest.approx(energy[3])
    assert np.all(np.diff(b.energy) >= -1e-15) and b.energy[-1] == pytest.approx(1.0)


def test_energy_galerkin_is_a_contraction():
    """Exact backward Euler dissipates vᵀMv + qᵀKq, so ‖A‖_Θ ≤ 1 and the energy-Galerkin
    reduced matrix (Θ-orthonormal V) has ‖A_r‖₂ ≤ 1 at every order (module docstring)."""
    system = DiscreteSystem(msd_model(n=20, m=2, a_M=0.05, a_K=1e-5, seed=6), backend="splu")
    A, _, _ = dense_abc(system.model)
    Th = _theta_dense(system, "energy")
    Ls = np.linalg.cholesky(Th)
    assert np.linalg.norm(Ls.T @ A @ np.linalg.inv(Ls.T), 2) <= 1 + 1e-12
    X = pod.collect_snapshots(system, pod.snapshot_inputs(system.m, 40, n_random=3, seed=3))
    from softtrack_cli.reduction.projection import make_reduced_model

    for r in (2, 5, 9, 14):
        b = pod.pod_bases(system, r, snapshots=X)
        A_r = b.W_effective.T @ A @ b.V
        assert np.linalg.norm(A_r, 2) <= 1 + 1e-10
        # the descriptor left basis W = E⁻ᵀ(ΘV) gives back W_r = ΘV and this A_r
        rm = make_reduced_model(system, b.V, b.W, "pod", design="backward-euler", coordinates="as-is")
        assert np.allclose(rm.W, b.W_effective, atol=1e-10 * np.abs(b.W_effective).max())
        assert np.allclose(rm.A, A_r, atol=1e-10)


def test_reduced_model_and_reducer_agree(system):
    rm = pod.proper_orthogonal_decomposition(system, 6, n_steps=30, seed=5)
    assert rm.method == "pod" and rm.r == 6 and rm.design == "zoh"
    assert 0 < rm.info["energy_captured_at_order"] <= 1
    reduce = pod.pod_reducer(system, n_steps=30, seed=5)
    rm2 = reduce(6)
    assert np.allclose(rm.A, rm2.A, atol=1e-10) and np.allclose(rm.B, rm2.B, atol=1e-12)
    assert reduce(3).r == 3


def test_bad_orders_are_refused(system):
    inputs = pod.snapshot_inputs(system.m, 3, n_random=0)
    with pytest.raises(DesignImpossibleError):
        pod.pod_bases(system, system.nx, inputs=inputs)
    with pytest.raises(ParameterError):
        pod.pod_bases(system, 0, inputs=inputs)
    with pytest.raises(ParameterError):
        pod.pod_bases(system, 2, inputs=inputs, inner_product="h1")
    with pytest.raises(ParameterError):
        pod.pod_bases(system, 2, snapshots=np.ones((3, 4)))
