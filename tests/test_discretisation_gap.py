"""The BE/ZOH distance of the full model (method.md §3, the Table I plateau hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from softtrack_cli.model.descriptor import DiscreteSystem
from softtrack_cli.reduction.discretisation_gap import be_zoh_distance, modal_discretisations
from softtrack_cli.reduction.norms import dense_h2_norm

from test_descriptor import chain_model, dense_AB


def dense_zoh(model):
    """Exact ZOH of the full first-order model ``(v, q)``, dense (small models only)."""
    n, m = model.n, model.m
    M, K, D = model.M.toarray(), model.K.toarray(), model.D.toarray()
    Mi = np.linalg.inv(M)
    Ac = np.block([[-Mi @ D, -Mi @ K], [np.eye(n), np.zeros((n, n))]])
    Bc = np.vstack([Mi @ model.H.T.toarray(), np.zeros((n, m))])
    aug = np.zeros((2 * n + m, 2 * n + m))
    aug[: 2 * n, : 2 * n], aug[: 2 * n, 2 * n :] = Ac, Bc
    Z = sla.expm(model.h * aug)
    C = np.hstack([np.zeros((model.output_rows("all").shape[0], n)), model.output_rows("all").toarray()])
    return Z[: 2 * n, : 2 * n], Z[: 2 * n, 2 * n :], C


@pytest.fixture(scope="module")
def chain():
    return DiscreteSystem(chain_model(n=12, m=2), backend="splu")


def test_all_modes_reproduce_both_full_discretisations(chain):
    """With every mode, the modal BE model is the descriptor model and the modal ZOH the exact ZOH."""
    model = chain.model
    (A1, B1, C1), (A2, B2, C2) = modal_discretisations(chain, model.n)
    A, B = dense_AB(model)
    C = np.hstack([np.zeros((C1.shape[0], model.n)), model.output_rows("all").toarray()])
    assert dense_h2_norm(A1, B1, C1) == pytest.approx(dense_h2_norm(A, B, C), rel=1e-9)
    Az, Bz, Cz = dense_zoh(model)
    assert dense_h2_norm(A2, B2, C2) == pytest.approx(dense_h2_norm(Az, Bz, Cz), rel=1e-9)
    gap = be_zoh_distance(chain, model.n)
    A_err = sla.block_diag(A, Az)
    dist = dense_h2_norm(A_err, np.vstack([B, Bz]), np.hstack([C, -Cz]))
    assert gap.distance == pytest.approx(dist, rel=1e-7)
    assert gap.relative_to_backward_euler == pytest.approx(dist / dense_h2_norm(A, B, C), rel=1e-7)


def test_distance_vanishes_as_h_goes_to_zero():
    """Both discretisations are first-order accurate in h: the distance shrinks with h."""
    gaps = [be_zoh_distance(DiscreteSystem(chain_model(n=12, m=2, h=h), backend="splu"), 12)
            for h in (0.04, 0.01, 0.0025)]
    rel = [g.relative_to_zoh for g in gaps]
    assert rel[0] > rel[1] > rel[2]
    assert rel[2] < 0.5 * rel[0]


def test_non_rayleigh_damping_is_refused():
    model = chain_model(n=8, m=2)
    D = model.D.tolil()
    D[0, 3] = D[3, 0] = 0.3
    bad = type(model)(M=model.M, K=model.K, D=D.tocsr(), H=model.H, C_m=model.C_m, C_t=model.C_t, h=model.h)
    with pytest.raises(ValueError, match="Rayleigh"):
        be_zoh_distance(DiscreteSystem(bad, backend="splu"), 8)


def test_trunk_plateau_hypothesis_in_numbers():
    """On the default trunk the BE/ZOH distance is ≈ 152 % of ‖G_BE‖, converged in the modes.

    A ZOH reduced model compared with the BE full model would plateau there, far above the
    paper's 24.67 % (Table I): the hypothesis of method.md §3 does not explain the paper's
    figure on this model (README, "Where softtrack departs from the paper").
    """
    from softtrack_cli.fem.build import assemble_structure, model_from_structure
    from softtrack_cli.fem.modal import rayleigh_for_modes
    from softtrack_cli.mesh.trunk import trunk_mesh
    from softtrack_cli.model.descriptor import DescriptorModel

    mesh = trunk_mesh(None)
    st = assemble_structure(mesh, young_modulus=450e3, poisson_ratio=0.45, density=1070.0)
    a_m, a_k, _ = rayleigh_for_modes(st.K, st.M, 0.07)
    measured = ["tip.x", "tip.y", "tip.z", "cable1", "cable2", "cable3", "cable4"]
    tracked = ["tip.x", "tip.y", "tip.z", "saddle = cable1 - cable2 + cable3 - cable4"]
    mech = model_from_structure(st, mesh, rayleigh_mass=a_m, rayleigh_stiffness=a_k, measured=measured,
                                tracked=tracked, pretension=0.1, tension_min=0.0, tension_max=1.5)
    system = DiscreteSystem(DescriptorModel.from_mechanical(mech, 0.04))
    g50, g100 = be_zoh_distance(system, 50), be_zoh_distance(system, 100)
    assert g100.relative_to_backward_euler == pytest.approx(g50.relative_to_backward_euler, rel=1e-2)
    assert 1.40 < g100.relative_to_backward_euler < 1.65
    assert g100.relative_to_zoh > 0.5          # even against the ZOH norm: far above 0.2467
    # the modes carry the full BE norm (the full model's is 0.04486, 60 impulse steps)
    from softtrack_cli.reduction.norms import h2_norm
    full, _ = h2_norm(system)
    assert g100.h2_backward_euler == pytest.approx(full, rel=5e-3)
