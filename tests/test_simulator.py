"""The Simulator protocol (model/simulator.py): the accurate plant and the design model offer
the same sampled full-order plant to lmi/, bound/ and simulate/.

Test model: the damped chain of test_bound.py (n = 10 DOFs, 2 cables: dense matrices are
affordable as an independent check).
"""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.bound.residual import simulate_projected
from softtrack_cli.model.descriptor import DiscreteSystem
from softtrack_cli.model.plant import AccuratePlant, ImpulsePrefix
from softtrack_cli.model.simulator import Simulator
from test_bound import H_STEP, chain, dense_AB, modal_bases, reduced_from_bases  # noqa: E402


@pytest.fixture(scope="module")
def plants():
    model, _ = chain()
    design = DiscreteSystem(model, backend="splu")
    accurate = AccuratePlant(model.M, model.D, model.K, model.H, H_STEP, backend="splu", threads=1)
    return model, design, accurate


def test_both_plants_are_simulators_and_other_objects_are_not(plants):
    _, design, accurate = plants
    assert isinstance(design, Simulator) and isinstance(accurate, Simulator)
    assert (design.kind, accurate.kind) == ("design-model", "accurate")
    assert (design.n_internal, accurate.n_internal) == (design.nx, 3 * accurate.n)
    assert design.h == accurate.h == H_STEP
    assert not isinstance(object(), Simulator)
    assert not isinstance(np.zeros(3), Simulator)


def test_design_model_period_map_is_A_z_plus_B_u(plants):
    """One period of the design model is x⁺ = A x + B u with A = E⁻¹F, B = E⁻¹G (method.md §2),
    checked against the dense matrices."""
    model, design, _ = plants
    A, B = dense_AB(model)
    rng = np.random.default_rng(3)
    z, u = rng.standard_normal((model.nx, 4)), rng.standard_normal((model.m, 4))
    scale = np.abs(A @ z + B @ u).max()
    assert np.abs(design.period_map(z, u) - (A @ z + B @ u)).max() <= 1e-12 * scale
    assert np.abs(design.period_map(z[:, 0]) - A @ z[:, 0]).max() <= 1e-12 * np.abs(A @ z[:, 0]).max()


def test_design_model_states_are_the_sampled_states(plants):
    model, design, _ = plants
    rng = np.random.default_rng(4)
    x = rng.standard_normal((model.nx, 3))
    state = design.initial_state(x)
    assert np.array_equal(design.sample(state), x) and state is not x
    assert design.zero_state(2).shape == (model.nx, 2) and not design.zero_state(2).any()
    n = model.n
    v, q = x[:n], x[n:]
    expected = 0.5 * (np.sum(v * (model.M @ v), axis=0) + np.sum(q * (model.K @ q), axis=0))
    assert np.allclose(design.energy(state), expected, rtol=1e-13, atol=0)


@pytest.mark.parametrize("which", ["design", "accurate"])
def test_iterate_yields_the_simulated_trajectory(plants, which):
    model, design, accurate = plants
    sim = design if which == "design" else accurate
    rng = np.random.default_rng(5)
    x0, U = rng.standard_normal((model.nx, 2)), rng.standard_normal((7, model.m, 2))
    stored = sim.simulate(x0, U)
    streamed = np.stack(list(sim.iterate(x0, U)))
    assert streamed.shape == (8, model.nx, 2)
    assert np.abs(streamed - stored).max() <= 1e-14 * np.abs(stored).max()


def test_the_impulse_prefix_continues_the_accurate_plant_only(plants):
    """bound's impulse method returns the accurate plant's response as a prefix tagged with its
    substeps and ρ∞, whose first period is the plant's own response to a unit pulse; the
    design model's response is not continued."""
    model, design, accurate = plants
    A, B = dense_AB(model)
    V, W, _ = modal_bases(model, 3)
    red = reduced_from_bases(model, V, W, A, B)
    U = np.random.default_rng(6).standard_normal((5, model.m, 6))
    got = simulate_projected(accurate, U, red, model.C_m, model.C_t, method="impulse")
    prefix = got.impulse
    assert isinstance(prefix, ImpulsePrefix)
    assert (prefix.substeps, prefix.rho_inf) == (accurate.substeps, accurate.rho_inf)
    assert prefix.periods == 5 and prefix.m == model.m
    one = accurate.sample(accurate.step(accurate.zero_state(model.m), np.eye(model.m)))
    y_m = model.C_m @ one[model.n:]
    p_m = model.C_m.shape[0]
    assert np.abs(prefix.markov[0, :p_m] - y_m).max() <= 1e-12 * np.abs(y_m).max()
    assert simulate_projected(design, U, red, model.C_m, model.C_t, method="impulse").impulse is None
    assert design.impulse_prefix(prefix.markov, prefix.energy, design.zero_state(model.m)) is None
