"""The corotational mechanics on quadratic (10-node, P2) tetrahedra (method.md §10b).

The same invariances and consistency checks as for P1 (tests/test_corotational.py), on the
P2 body: the rest tangents are the linear P2 stiffness of fem/p2.py, rigid motions of an
unconstrained body have no force and keep the cables, force and tangent are the derivatives
of the energy (finite differences), the weight, small motions against the linear P2 plant,
and a slender cantilever against the elastica on a P2 mesh.

Test bodies: clamped beams from ``mesh.box.beam_body`` with straight mid-edge nodes.
"""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.fem.build import build_mechanical_model
from softtrack_cli.fem.corotational import CorotationalBody, linearised_model, solve_equilibrium
from softtrack_cli.fem.elasticity import free_dofs_from_fixed_nodes, restrict
from softtrack_cli.fem.modal import rayleigh_for_modes
from softtrack_cli.fem.p2 import assemble_stiffness_p2, body_quadratic_tets
from softtrack_cli.mesh.box import beam_body
from softtrack_cli.model.loads import region_load
from softtrack_cli.simulate.loop_plants import FullOrderPlant
from softtrack_cli.simulate.nonlinear_plant import CorotationalPlant

from test_corotational import assert_follows_the_elastica, rotation

H = 0.04  # s
YOUNG, NU, RHO = 450e3, 0.45, 1070.0


def p2_beam(pretension: float = 0.05):
    """(mesh, P2 MechanicalModel at rest, P2 CorotationalBody) of a 10 cm test beam."""
    mesh = beam_body(0.1, 0.01, 0.01, (4, 1, 1), n_cables=2, cable_points=4)
    kw = dict(young_modulus=YOUNG, poisson_ratio=NU, density=RHO, lumped_mass=False,
              measured=["tip.x", "tip.y", "cable1", "cable2"], tracked=["tip.x", "tip.y"],
              pretension=pretension, tension_min=0.0, tension_max=0.5, element="P2")
    m0 = build_mechanical_model(mesh, rayleigh_mass=0.0, rayleigh_stiffness=0.0, **kw)
    a_M, a_K = rayleigh_for_modes(m0.K, m0.M, 0.07)[:2]
    mech = build_mechanical_model(mesh, rayleigh_mass=a_M, rayleigh_stiffness=a_K, **kw)
    body = CorotationalBody.from_mesh(mesh, mech.free_dofs, young_modulus=YOUNG, poisson_ratio=NU,
                                      density=RHO, element="P2")
    return mesh, mech, body


@pytest.fixture(scope="module")
def beam2():
    return p2_beam()


def bent_p2(nodes: np.ndarray, free: np.ndarray, angle: float) -> np.ndarray:
    """A displacement of the 10-node mesh's nodes that bends the beam about z (a circular arc)."""
    L = nodes[:, 0].max()
    kappa = angle / L
    s, y = nodes[:, 0], nodes[:, 1] - nodes[:, 1].mean()
    r = 1.0 / kappa
    x_new = (r - y) * np.sin(s * kappa)
    y_new = r - (r - y) * np.cos(s * kappa) + nodes[:, 1].mean()
    return np.column_stack([x_new - nodes[:, 0], y_new - nodes[:, 1], np.zeros(len(nodes))]).ravel()[free]


def test_p2_body_has_quadrature_cells_and_its_rest_tangents_are_the_p2_stiffness(beam2):
    mesh, mech, body = beam2
    el = body.elasticity
    assert el.nodes_per_element == 10 and el.cells_per_element == 4
    assert el.n_cells == 4 * len(mesh.tets)
    qt = body_quadratic_tets(mesh)
    K = restrict(assemble_stiffness_p2(qt, YOUNG, NU), mech.free_dofs)
    assert abs(K - mech.K).max() <= 1e-12 * abs(K).max()
    zero = np.zeros(body.n)
    scale = abs(K).max()
    assert abs(el.rotated_stiffness(zero) - K).max() <= 1e-12 * scale
    assert abs(el.tangent(zero) - K).max() <= 1e-12 * scale
    u = 1e-9 * np.random.default_rng(1).standard_normal(body.n)
    f, _ = el.forces(u)
    assert np.linalg.norm(f[:, 0] - K @ u) <= 1e-6 * np.linalg.norm(K @ u)
    # cables and markers attach through the P2 shape functions, as the linear model's H, C
    assert abs(body.cables.jacobian(zero) - mech.H).max() <= 1e-12
    J = body.base_output_jacobian(zero)
    assert abs(J[:2] - mech.C_m[:2]).max() <= 1e-12  # tip.x, tip.y


def test_rigid_rotation_of_a_free_p2_body_has_no_force_and_keeps_the_cables(beam2):
    mesh = beam2[0]
    qt = body_quadratic_tets(mesh)
    free = np.arange(3 * qt.n_nodes)
    body = CorotationalBody.from_mesh(mesh, free, young_modulus=YOUNG, poisson_ratio=NU, density=RHO, element="P2")
    X = qt.nodes
    K_scale = abs(body.elasticity.rotated_stiffness(np.zeros(body.n))).max()
    for axis, angle in (((0, 0, 1), 0.7), ((1, 2, 3), 2.5)):
        Q = rotation(axis, angle)
        p0 = mesh.cables[0].points[0]
        u = ((X - p0) @ Q.T + p0 - X).ravel()
        f, state = body.elasticity.forces(u)
        assert np.abs(f).max() <= 1e-10 * K_scale * np.abs(u).max()
        assert abs(body.elasticity.energy(u)[0]) <= 1e-18
        assert np.allclose(np.moveaxis(state.R[:, :, :, 0], 2, 0), Q, atol=1e-12)  # every cell
        # the rotated stiffness is R K_e Rᵀ for one rotation of the whole body
        K_R = body.elasticity.rotated_stiffness(u, state).toarray()
        K0 = body.elasticity.rotated_stiffness(np.zeros(body.n)).toarray()
        Qb = np.kron(np.eye(qt.n_nodes), Q)
        assert np.abs(K_R - Qb @ K0 @ Qb.T).max() <= 1e-10 * K_scale
        lengths = body.cables.lengths(u)[:, 0]
        assert lengths[0] == pytest.approx(body.cables.rest_lengths[0], rel=1e-12)
        d = body.cables.rest_segments + np.asarray(body.cables.segment_map @ u).reshape(-1, 3)
        first = np.r_[True, np.diff(body.cables.cable_of_segment) != 0]
        assert np.allclose(np.linalg.norm(d, axis=1)[~first],
                           np.linalg.norm(body.cables.rest_segments, axis=1)[~first], rtol=1e-12)


def test_p2_force_and_tangent_are_the_derivatives_of_the_energy(beam2):
    mesh, mech, body = beam2
    qt = body_quadratic_tets(mesh)
    el = body.elasticity
    rng = np.random.default_rng(2)
    u = bent_p2(qt.nodes, mech.free_dofs, 1.0) + 1e-4 * rng.standard_normal(body.n)  # ~57° at the tip
    f, _ = el.forces(u)
    lam = np.array([0.4, 0.1])
    K = body.static_tangent(u, lam)
    assert abs(K - K.T).max() <= 1e-12 * abs(K).max()
    K_R = el.rotated_stiffness(u)
    for _ in range(3):
        d = rng.standard_normal(body.n)
        eps = 1e-7
        fd = (el.energy(u + eps * d)[0] - el.energy(u - eps * d)[0]) / (2 * eps)
        assert fd == pytest.approx(f[:, 0] @ d, rel=1e-6)
        fl = lam @ (body.cables.lengths(u + eps * d) - body.cables.lengths(u - eps * d))[:, 0] / (2 * eps)
        assert -fl == pytest.approx(body.cables.forces(u, lam)[:, 0] @ d, rel=1e-6)
        eps = 1e-6
        rp = body.static_residual(u + eps * d, lam)[0][:, 0]
        rm = body.static_residual(u - eps * d, lam)[0][:, 0]
        fdK = (rp - rm) / (2 * eps)
        assert np.linalg.norm(fdK - K @ d) <= 1e-6 * np.linalg.norm(K @ d)
        assert np.linalg.norm(fdK - K_R @ d) > 1e-3 * np.linalg.norm(K @ d)


def test_p2_weight_is_the_body_weight(beam2):
    mesh, mech, body = beam2
    qt = body_quadratic_tets(mesh)
    g = np.array([0.0, 0.0, -9.81])
    full = CorotationalBody.from_mesh(mesh, np.arange(3 * qt.n_nodes), young_modulus=YOUNG, poisson_ratio=NU,
                                      density=RHO, gravity=g, element="P2")
    total = full.weight.reshape(-1, 3).sum(axis=0)
    assert np.allclose(total, RHO * 0.1 * 0.01 * 0.01 * g, rtol=1e-12)
    # straight elements: −ρVg/20 on the vertices (their shape functions integrate to −V/20)
    verts = full.weight.reshape(-1, 3)[: qt.n_vertices, 2]
    assert np.all(verts > 0)  # pushed up: the negative integral of the vertex functions


def test_small_motions_of_the_p2_plant_are_the_linear_p2_plant(beam2):
    mesh, mech, body = beam2
    eq = solve_equilibrium(body, mech.pretension)
    lin = linearised_model(body, mech, eq)
    L, T = 0.1, 30
    base = np.zeros((T, 2))
    base[:, 0] = 1.0  # a step on cable 1
    diffs = {}
    for amplitude in (1e-6, 4e-6):
        nl = CorotationalPlant.build(body, lin, H, substeps=5, equilibrium=eq)
        ac = FullOrderPlant.accurate(lin, H, substeps=5, input_jump="filtered", threads=1)

        def run(plant, inputs):
            state = plant.initial()
            ys = [np.concatenate(plant.outputs(state))]
            for uk in inputs:
                state = plant.step(state, uk)
                ys.append(np.concatenate(plant.outputs(state)))
            return np.array(ys)

        y_ac = run(ac, base)
        scale = amplitude * L / np.abs(y_ac[:, :2]).max()
        y_ac, y_nl = run(ac, scale * base), run(nl, scale * base)
        diffs[amplitude] = np.abs(y_nl - y_ac).max() / np.abs(y_ac).max()
    assert diffs[1e-6] < 1.5e-6, diffs
    assert 3.8 < diffs[4e-6] / diffs[1e-6] < 4.2, diffs  # the nonlinearity, ∝ the amplitude


def test_p2_cantilever_follows_the_elastica():
    L, b = 0.2, 0.01
    mesh = beam_body(L, b, b, (20, 1, 1), n_cables=2, cable_points=2)
    E, nu = 1.0e6, 0.3
    qt = body_quadratic_tets(mesh)
    free = free_dofs_from_fixed_nodes(qt.n_nodes, qt.fixed_nodes)
    body = CorotationalBody.from_mesh(mesh, free, young_modulus=E, poisson_ratio=nu, density=RHO, element="P2")
    load = region_load(qt.nodes, free, mesh.markers[0].point, 0.75 * b)  # the end face's nodes
    # P2 does not lock: the mesh's bending stiffness is the beam theory's to a few per cent
    # (shear and the clamp's Poisson effect make up the rest)
    assert 0.9 < assert_follows_the_elastica(body, load, L) / (E * b**4 / 12) < 1.1
