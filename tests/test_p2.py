"""Quadratic (P2) tetrahedra: quadrature, patch tests, mass, beam theory, scikit-fem, attachment
(method.md §2b)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from softtrack_cli.fem.build import assemble_structure, build_mechanical_model
from softtrack_cli.fem.cables import attach_cable, cable_length, cable_row
from softtrack_cli.fem.elasticity import assemble_stiffness, free_dofs_from_fixed_nodes, lame_parameters
from softtrack_cli.fem.mass import assemble_mass
from softtrack_cli.fem.modal import natural_frequencies
from softtrack_cli.fem.outputs import marker_rows
from softtrack_cli.fem.p2 import (
    assemble_mass_p2,
    assemble_stiffness_p2,
    body_quadratic_tets,
    element_volumes_p2,
    quadratic_tets,
    shape_values,
)
from softtrack_cli.fem.quadrature import DEGREE_2, DEGREE_5
from softtrack_cli.mesh.box import beam_body, box_mesh
from softtrack_cli.mesh.quadratic import LOCAL_EDGES, EdgeClamp, fixed_edges, mesh_edges, mid_edge_nodes
from softtrack_cli.mesh.trunk import TrunkParams, trunk_mesh
from softtrack_cli.mesh.types import BodyMesh, Cable, Marker

E_Y, NU, RHO = 450e3, 0.45, 1070.0


def jittered_box(lx=0.1, ly=0.05, lz=0.04, cells=(3, 2, 2), amount=0.2, seed=1):
    """A box mesh with its interior vertices moved randomly (general, straight elements)."""
    nodes, tets = box_mesh(lx, ly, lz, *cells)
    h = np.array([lx / cells[0], ly / cells[1], lz / cells[2]])
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    interior = np.all((nodes > lo + 1e-12) & (nodes < hi - 1e-12), axis=1)
    nodes = nodes.copy()
    nodes[interior] += amount * h * np.random.default_rng(seed).uniform(-1, 1, size=(interior.sum(), 3))
    return nodes, tets


def rigid_motions(nodes):
    """(3N, 6): three translations and three linearised rotations ω × x."""
    x = nodes - nodes.mean(axis=0)
    R = np.zeros((3 * len(nodes), 6))
    for a in range(3):
        R[a::3, a] = 1.0
    for k, w in enumerate(np.eye(3)):
        R[:, 3 + k] = np.cross(w, x).ravel()
    return R


@pytest.fixture(scope="module")
def box_p2():
    nodes, tets = jittered_box()
    return quadratic_tets(nodes, tets, np.zeros(0, np.int64))


@pytest.fixture(scope="module")
def coarse_trunk():
    return trunk_mesh(TrunkParams(n_radial=2, n_axial=12))


# --- quadrature and shape functions ---------------------------------------------------------


@pytest.mark.parametrize("rule", [DEGREE_2, DEGREE_5], ids=["degree2", "degree5"])
def test_quadrature_integrates_every_barycentric_monomial_up_to_its_degree(rule):
    assert np.all(rule.weights > 0) and rule.weights.sum() == pytest.approx(1.0, abs=1e-15)
    assert np.all(rule.points >= 0) and np.allclose(rule.points.sum(axis=1), 1.0)
    for alpha in itertools.product(range(rule.degree + 2), repeat=4):
        degree = sum(alpha)
        if degree > rule.degree + 1:
            continue
        exact = 6.0 * np.prod([math.factorial(a) for a in alpha]) / math.factorial(degree + 3)  # / V
        value = rule.weights @ np.prod(rule.points ** np.array(alpha), axis=1)
        if degree <= rule.degree:
            assert value == pytest.approx(exact, rel=1e-13, abs=1e-16), alpha
    # one degree more is not exact for every monomial (the rule's degree is what it says)
    higher = [
        abs(rule.weights @ np.prod(rule.points ** np.array(a), axis=1)
            - 6.0 * np.prod([math.factorial(k) for k in a]) / math.factorial(sum(a) + 3))
        for a in itertools.product(range(rule.degree + 2), repeat=4) if sum(a) == rule.degree + 1
    ]
    assert max(higher) > 1e-6


def test_shape_functions_are_nodal_and_reproduce_quadratics():
    vertices = np.eye(4)
    mids = 0.5 * (vertices[LOCAL_EDGES[:, 0]] + vertices[LOCAL_EDGES[:, 1]])
    nodal = shape_values(np.vstack([vertices, mids]))
    assert np.allclose(nodal, np.eye(10), atol=1e-15)
    rng = np.random.default_rng(0)
    X = np.vstack([rng.normal(size=(4, 3))])
    X10 = np.vstack([X, 0.5 * (X[LOCAL_EDGES[:, 0]] + X[LOCAL_EDGES[:, 1]])])
    lam = rng.dirichlet(np.ones(4), size=20)
    x = lam @ X
    N = shape_values(lam)
    assert np.allclose(N.sum(axis=1), 1.0)
    for p in [lambda y: y[:, 0] ** 2, lambda y: y[:, 1] * y[:, 2], lambda y: 3 - y[:, 0] + 2 * y[:, 2] ** 2]:
        assert np.allclose(N @ p(X10), p(x), atol=1e-12)


# --- patch tests, rigid motions, mass --------------------------------------------------------


def quadratic_fields(nodes):
    """Every quadratic displacement field at the nodes (3N, 30) and its body force (30, 3)."""
    lam, mu = lame_parameters(E_Y, NU)
    monomials = [(i, j) for i in range(3) for j in range(i, 3)]  # x_i x_j
    U, B = [], []
    for comp in range(3):
        for kind in ["1", "x", "y", "z"] + monomials:
            u = np.zeros((len(nodes), 3))
            H = np.zeros((3, 3, 3))  # u_c = Σ_ij H[c, i, j] x_i x_j / 2 (second derivatives)
            if kind == "1":
                u[:, comp] = 1.0
            elif isinstance(kind, str):
                u[:, comp] = nodes[:, "xyz".index(kind)]
            else:
                i, j = kind
                u[:, comp] = nodes[:, i] * nodes[:, j]
                H[comp, i, j] += 1.0
                H[comp, j, i] += 1.0
            # b = −div σ = −(μ Δu + (λ + μ) ∇(div u)), with ∂_i∂_j u_c = H[c, i, j]
            lap = np.einsum("cii->c", H)
            grad_div = np.einsum("iij->j", H)
            U.append(u.ravel())
            B.append(-(mu * lap + (lam + mu) * grad_div))
    return np.array(U).T, np.array(B)


def test_p2_patch_test_every_quadratic_field_is_exact(box_p2):
    # A quadratic field is in the P2 space of straight elements: the Galerkin equations hold
    # exactly at every node whose shape function vanishes on the boundary, K u = ∫ N b dV,
    # with the constant body force b = −div σ(u).
    qt = box_p2
    K = assemble_stiffness_p2(qt, E_Y, NU)
    M = assemble_mass_p2(qt, 1.0)  # row sums of ρ = 1: ∫ N_a dV
    X = qt.nodes
    lo, hi = X.min(axis=0), X.max(axis=0)
    on_boundary = np.any(np.isclose(X, lo) | np.isclose(X, hi), axis=1)
    interior = np.flatnonzero(~on_boundary)
    assert interior.size > 20
    dofs = (3 * interior[:, None] + np.arange(3)).ravel()
    U, B = quadratic_fields(X)
    mass_rows = np.asarray(M.sum(axis=1)).ravel()  # 3 per node, the same ∫ N_a dV
    for k in range(U.shape[1]):
        force = np.tile(B[k], len(X)) * mass_rows
        residual = (K @ U[:, k] - force)[dofs]
        scale = abs(K).max() * np.abs(U[:, k]).max()
        assert np.abs(residual).max() <= 1e-10 * scale, k


def test_p1_patch_test_every_linear_field_is_exact_and_a_quadratic_one_is_not():
    nodes, tets = jittered_box()
    K = assemble_stiffness(nodes, tets, E_Y, NU)
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    interior = np.flatnonzero(~np.any(np.isclose(nodes, lo) | np.isclose(nodes, hi), axis=1))
    dofs = (3 * interior[:, None] + np.arange(3)).ravel()
    U, B = quadratic_fields(nodes)
    scale = abs(K).max() * np.abs(U).max()
    linear = [k for k in range(30) if k % 10 < 4]
    assert np.abs((K @ U[:, linear])[dofs]).max() <= 1e-10 * scale
    M = assemble_mass(nodes, tets, 1.0)
    k = 10 + 4  # u_y = x²: not in the P1 space, the equations are off
    force = np.tile(B[k], len(nodes)) * np.asarray(M.sum(axis=1)).ravel()
    assert np.abs((K @ U[:, k] - force)[dofs]).max() > 0.05 * np.abs(force[dofs]).max()


@pytest.mark.parametrize("curved", [False, True], ids=["box", "curved-trunk"])
def test_rigid_motions_give_zero_force(curved, box_p2, coarse_trunk):
    qt = body_quadratic_tets(coarse_trunk) if curved else box_p2
    if curved:
        assert qt.curved.any()
    K = assemble_stiffness_p2(qt, E_Y, NU)
    R = rigid_motions(qt.nodes)
    force = K @ R
    assert np.abs(force).max() <= 1e-10 * abs(K).max() * np.abs(R).max()
    # and nothing else is free: the seventh smallest eigenvalue is an elastic one
    M = assemble_mass_p2(qt, RHO)
    vals = spla.eigsh(K, 7, M, sigma=-1.0, which="LM", return_eigenvectors=False)
    vals = np.sort(vals)
    assert np.all(np.abs(vals[:6]) <= 1e-8 * vals[6])


@pytest.mark.parametrize("lumped", [False, True], ids=["consistent", "hrz"])
def test_mass_integrates_the_density_to_the_body_mass(lumped, box_p2, coarse_trunk):
    nodes, tets = jittered_box()
    volume = 0.1 * 0.05 * 0.04
    M = assemble_mass_p2(box_p2, RHO, lumped=lumped)
    for a in range(3):
        assert M[a::3, a::3].sum() == pytest.approx(RHO * volume, rel=1e-12)
    if lumped:
        assert M.nnz == M.shape[0] and M.diagonal().min() > 0
    # the curved trunk: the volume of the frustum to third order in the mesh size
    p = TrunkParams(n_radial=2, n_axial=12)
    r0, r1 = p.base_diameter / 2, p.tip_diameter / 2
    frustum = np.pi * p.length / 3 * (r0**2 + r0 * r1 + r1**2)
    qt = body_quadratic_tets(coarse_trunk)
    M = assemble_mass_p2(qt, RHO, lumped=lumped)
    assert M[::3, ::3].sum() == pytest.approx(RHO * element_volumes_p2(qt).sum(), rel=1e-12)
    straight = quadratic_tets(coarse_trunk.nodes, coarse_trunk.tets, coarse_trunk.fixed_nodes)
    err_curved = abs(element_volumes_p2(qt).sum() / frustum - 1)
    err_straight = abs(element_volumes_p2(straight).sum() / frustum - 1)
    assert err_curved < 1e-2 * err_straight and err_curved < 5e-4, (err_curved, err_straight)


def test_hrz_lumping_is_positive_where_row_sums_are_not(box_p2):
    Mc = assemble_mass_p2(box_p2, RHO)
    row_sums = np.asarray(Mc.sum(axis=1)).ravel()
    assert row_sums[: 3 * box_p2.n_vertices].min() < 0  # row-sum lumping would fail
    Ml = assemble_mass_p2(box_p2, RHO, lumped=True)
    assert Ml.diagonal().min() > 0


# --- beam theory and convergence orders -----------------------------------------------------

BEAM_L, BEAM_W, BEAM_H = 0.2, 0.01, 0.01


def cantilever_frequency(element, cells, nu=0.3):
    body = beam_body(BEAM_L, BEAM_W, BEAM_H, cells=cells)
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=nu, density=RHO, element=element)
    return natural_frequencies(s.K, s.M, 1).frequencies_hz[0]


def test_slender_cantilever_p2_within_1_percent_of_euler_bernoulli_where_p1_is_10_percent_off():
    # L/h = 20: shear and rotary inertia move the first frequency by about 0.2 %.
    inertia = BEAM_W * BEAM_H**3 / 12
    f_eb = 1.875104**2 / (2 * np.pi) * np.sqrt(E_Y * inertia / (RHO * BEAM_W * BEAM_H * BEAM_L**4))
    cells = (20, 2, 2)
    f2 = cantilever_frequency("P2", cells)
    f1 = cantilever_frequency("P1", cells)
    assert abs(f2 / f_eb - 1) <= 0.01, f2 / f_eb - 1
    assert f1 / f_eb - 1 > 0.10, f1 / f_eb - 1


def free_box_frequency(element, n):
    """First elastic frequency of a free 4:1:1 box on an n × (n/4) × (n/4) cell mesh.

    A free body has smooth modes (no clamped edge, whose corner singularity would cap both
    elements' rates at the same value), so the asymptotic orders are those of the theory.
    """
    nodes, tets = box_mesh(0.2, 0.05, 0.05, n, n // 4, n // 4)
    if element == "P2":
        qt = quadratic_tets(nodes, tets, np.zeros(0, np.int64))
        K, M = assemble_stiffness_p2(qt, E_Y, 0.3), assemble_mass_p2(qt, RHO)
    else:
        K, M = assemble_stiffness(nodes, tets, E_Y, 0.3), assemble_mass(nodes, tets, RHO)
    vals = natural_frequencies(K, M, 8, shift=-(2 * np.pi) ** 2).eigenvalues
    vals = np.sort(vals)
    assert np.all(np.abs(vals[:6]) <= 1e-7 * vals[6])
    return np.sqrt(vals[6]) / (2 * np.pi)


def test_observed_frequency_convergence_orders_are_two_for_p1_and_four_for_p2():
    # n = 8, 12, 16 cells along the box (2 to 4 across): P1 measures 1.99, P2 3.65 (P2
    # approaches 4 from below: 3.6 from n = 12, 16 and the n = 20 mesh).
    from softtrack_cli.fem.convergence import convergence_estimate

    levels = np.array([8, 12, 16])
    h = 0.2 / levels
    p1 = [free_box_frequency("P1", n) for n in levels]
    p2 = [free_box_frequency("P2", n) for n in levels]
    assert p1[0] > p1[1] > p1[2] and p2[0] > p2[1] > p2[2]  # both converge from above
    est1, est2 = convergence_estimate(h, p1, "P1"), convergence_estimate(h, p2, "P2")
    assert est1.order_observed and est2.order_observed
    assert 1.7 <= est1.order <= 2.4, est1.order
    assert 3.3 <= est2.order <= 4.7, est2.order
    # the two extrapolations agree on the converged frequency, P1's far off on its own
    assert est1.estimate == pytest.approx(est2.estimate, rel=2e-2)
    assert abs(p2[-1] / est2.estimate - 1) < 1e-3 < abs(p1[-1] / est2.estimate - 1)


# --- scikit-fem --------------------------------------------------------------------------------


def test_generalised_eigenvalues_match_scikit_fem_element_tet_p2():
    skfem = pytest.importorskip("skfem")
    from skfem.helpers import dot
    from skfem.models.elasticity import linear_elasticity

    nodes, tets = jittered_box(cells=(4, 2, 2))
    clamped = np.flatnonzero(np.isclose(nodes[:, 0], 0.0))
    # softtrack: straight mid-edge nodes, the clamped face's edges fixed
    body = BodyMesh(nodes=nodes, tets=tets, fixed_nodes=clamped, cables=(), markers=())
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=NU, density=RHO, element="P2")
    ours = natural_frequencies(s.K, s.M, 10).eigenvalues
    # scikit-fem: its own P2 on the same P1 mesh, every DOF of the facets on x = 0 fixed
    basis = skfem.Basis(skfem.MeshTet(nodes.T.copy(), tets.T.copy()), skfem.ElementVector(skfem.ElementTetP2()))
    lam, mu = lame_parameters(E_Y, NU)
    K = skfem.asm(linear_elasticity(lam, mu), basis)

    @skfem.BilinearForm
    def mass(u, v, w):
        return RHO * dot(u, v)

    M = skfem.asm(mass, basis)
    fixed = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
    free = np.setdiff1d(np.arange(basis.N), fixed)
    assert free.size == s.K.shape[0]
    Kf, Mf = K[free][:, free], M[free][:, free]
    theirs = np.sort(spla.eigsh(Kf.tocsc(), 10, Mf.tocsc(), sigma=0.0, which="LM", tol=1e-13,
                                return_eigenvectors=False))
    assert np.allclose(ours, theirs, rtol=1e-8, atol=0), np.abs(ours / theirs - 1).max()


# --- mid-edge nodes, fixed regions ---------------------------------------------------------


def test_mid_edge_nodes_of_the_trunk_lie_on_the_frustum_and_the_base_face_is_clamped(coarse_trunk):
    body = coarse_trunk
    me = body.mid_edge
    assert me is not None and me.curved_surface
    p = TrunkParams(n_radial=2, n_axial=12)
    radius = p.radius_at(me.points[:, 2])
    r = np.hypot(me.points[:, 0], me.points[:, 1])
    outer = np.isclose(np.hypot(*body.nodes[me.edges[:, 0], :2].T), p.radius_at(body.nodes[me.edges[:, 0], 2])) & \
        np.isclose(np.hypot(*body.nodes[me.edges[:, 1], :2].T), p.radius_at(body.nodes[me.edges[:, 1], 2]))
    # every mid-edge node of a lateral-surface edge is on the surface, none is outside it
    assert np.all(r <= radius * (1 + 1e-12))
    on = np.isclose(r, radius, rtol=1e-12)
    assert on.sum() >= outer.sum() - 0  # (outer chords inside a cross-section are surface edges)
    # fixed mid-edge nodes: exactly the edges of the base face z = 0
    base = np.flatnonzero(np.all(np.isclose(body.nodes[me.edges, 2], 0.0), axis=1))
    assert np.array_equal(me.fixed, base)
    assert np.allclose(me.points[me.fixed, 2], 0.0)


def test_edge_rule_clamps_a_face_not_a_chord_between_two_clamped_regions():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    edges = np.array([[0, 1], [0, 2], [1, 2], [3, 4]])
    points = 0.5 * (nodes[edges[:, 0]] + nodes[edges[:, 1]])
    plane = EdgeClamp(np.array([0, 1, 2]), lambda p: np.isclose(p[:, 2], 0.0))
    box_a = EdgeClamp(np.array([3]), lambda p: np.all(np.abs(p - nodes[3]) < 0.1, axis=1))
    box_b = EdgeClamp(np.array([4]), lambda p: np.all(np.abs(p - nodes[4]) < 0.1, axis=1))
    assert fixed_edges(5, edges, points, [plane, box_a, box_b]).tolist() == [0, 1, 2]
    # one index selector that names both ends fixes the edge between them
    assert fixed_edges(5, edges, points, [EdgeClamp(np.array([3, 4]))]).tolist() == [3]


def test_config_selectors_fix_the_clamped_faces_mid_edge_nodes(tmp_path):
    from softtrack_cli.config import MeshSection
    from softtrack_cli.stages.mesh_setup import apply_overrides_and_check, generate_body, with_mid_edge_nodes

    section = MeshSection.model_validate({
        "source": "box", "box": {"length": 0.1, "width": 0.02, "height": 0.02, "divisions": [4, 2, 2]},
        "fixed": [{"plane": [[0, 0, 0], [1, 0, 0]]}],
    })
    raw, file_index = generate_body(section, tmp_path)
    body = with_mid_edge_nodes(apply_overrides_and_check(raw, section, file_index), section, file_index)
    me = body.mid_edge
    on_face = np.flatnonzero(np.all(np.isclose(body.nodes[me.edges, 0], 0.0), axis=1))
    assert np.array_equal(me.fixed, on_face) and on_face.size > 0
    assert not me.curved_surface


# --- cables and markers through the P2 shape functions ---------------------------------------


@pytest.fixture(scope="module")
def trunk_cable(coarse_trunk):
    qt = body_quadratic_tets(coarse_trunk)
    cable = attach_cable(coarse_trunk.nodes, coarse_trunk.tets, coarse_trunk.cables[0])
    return coarse_trunk, qt, cable


def test_p2_cable_row_is_the_derivative_of_the_cable_length(trunk_cable):
    body, qt, cable = trunk_cable
    row = cable_row(body.tets, cable, qt.n_nodes, qt).toarray().ravel()
    rng = np.random.default_rng(3)
    d = rng.normal(size=3 * qt.n_nodes) * 1e-3
    L0 = cable_length(body.nodes, body.tets, cable, interpolation=qt)
    eps = 1e-6
    fd = -(cable_length(body.nodes, body.tets, cable, eps * d, qt)
           - cable_length(body.nodes, body.tets, cable, -eps * d, qt)) / (2 * eps)
    assert row @ d == pytest.approx(fd, rel=1e-6)
    assert L0 == pytest.approx(np.linalg.norm(np.diff(cable.points, axis=0), axis=1).sum(), rel=1e-12)
    # the attached points sit where the P2 map puts them: the rest length is the polyline's
    nodes_, w = qt.point_weights(cable.tet_index, cable.barycentric)
    assert np.allclose(np.einsum("ka,kai->ki", w, qt.nodes[nodes_]), cable.points[1:], atol=1e-12)


def test_p2_marker_rows_move_with_any_quadratic_field_exactly(box_p2):
    nodes = box_p2.nodes[: box_p2.n_vertices]
    tets = box_p2.tets[:, :4]
    rng = np.random.default_rng(5)
    pts = np.array([[0.031, 0.017, 0.012], [0.1, 0.05, 0.04], [0.07, 0.025, 0.0]])
    body = BodyMesh(nodes=nodes, tets=tets, fixed_nodes=np.array([0]), cables=(),
                    markers=tuple(Marker(f"m{i}", p) for i, p in enumerate(pts)))
    free = np.arange(3 * box_p2.n_nodes)
    C = marker_rows(body, free, box_p2).matrix
    A = rng.normal(size=(3, 3, 3))
    field = lambda x: np.einsum("cij,ki,kj->kc", A, x, x) + x @ rng.normal(size=(3, 3)) * 0  # noqa: E731
    u = field(box_p2.nodes).ravel()
    assert np.allclose(C @ u, field(pts).ravel(), atol=1e-13)


def test_p2_attachment_in_curved_elements_matches_the_isoparametric_map(coarse_trunk):
    qt = body_quadratic_tets(coarse_trunk)
    curved = np.flatnonzero(qt.curved)[:50]
    rng = np.random.default_rng(2)
    lam = rng.dirichlet(np.ones(4), size=curved.size)
    X = qt.nodes[qt.tets[curved]]
    straight_point = np.einsum("ka,kai->ki", lam, X[:, :4])
    nodes_, w = qt.point_weights(curved, lam)
    assert np.allclose(np.einsum("ka,kai->ki", w, qt.nodes[nodes_]), straight_point, atol=1e-14)
    # a linear field is interpolated exactly (isoparametric), wherever the point is
    G = rng.normal(size=(3, 3))
    assert np.allclose(qt.interpolate(curved, lam, qt.nodes @ G), straight_point @ G, atol=1e-14)


def test_p2_model_end_to_end_on_the_trunk(coarse_trunk):
    kwargs = dict(young_modulus=E_Y, poisson_ratio=NU, density=RHO, rayleigh_mass=1.0, rayleigh_stiffness=1e-3,
                  lumped_mass=False, measured=["tip", "cable1", "cable2", "cable3", "cable4"], tracked=["tip"],
                  pretension=0.1, tension_min=0.0, tension_max=1.5)
    p1 = build_mechanical_model(coarse_trunk, **kwargs)
    p2 = build_mechanical_model(coarse_trunk, element="P2", **kwargs)
    assert p2.n > 5 * p1.n and p2.m == p1.m and p2.C_m.shape[0] == p1.C_m.shape[0]
    # the cable rows of C are the rows of H, and a pulled cable bends the tip towards itself
    assert abs(p2.C_m[3:] - p2.H).max() == 0
    from softtrack_cli.linsolve import factorize

    q = factorize(p2.K, spd=True).solve(p2.H[[0]].T.toarray()[:, 0])
    tip = p2.C_m[:3] @ q
    assert tip[0] > 0 and abs(tip[1]) < 1e-2 * tip[0]  # cable1 at +x (the mesh is not symmetric)
    # P1 locks: it is stiffer than P2 on the same mesh
    q1 = factorize(p1.K, spd=True).solve(p1.H[[0]].T.toarray()[:, 0])
    assert (p1.C_m[:3] @ q1)[0] < 0.8 * tip[0]


def test_p2_paraview_file_round_trips_as_tetra10(tmp_path, coarse_trunk):
    import meshio

    from softtrack_cli.export.mesh_files import atomic_write_mesh, body_to_meshio_quadratic

    qt = body_quadratic_tets(coarse_trunk)
    path = atomic_write_mesh(body_to_meshio_quadratic(coarse_trunk), tmp_path / "p2.vtu")
    back = meshio.read(path)
    assert back.cells[0].type == "tetra10"
    assert np.array_equal(back.cells[0].data, qt.tets)
    assert np.allclose(back.points, qt.nodes)
    # VTK order: node 4 + k is on edge LOCAL_EDGES[k] of the element (straight elements: midpoint)
    straight = np.flatnonzero(~qt.curved)
    X = back.points[back.cells[0].data[straight]]
    assert np.allclose(X[:, 4:], 0.5 * (X[:, LOCAL_EDGES[:, 0]] + X[:, LOCAL_EDGES[:, 1]]))
    assert back.point_data["fixed"].sum() == len(qt.fixed_nodes)


def test_push_loads_of_a_p2_model(coarse_trunk):
    from softtrack_cli.model.loads import point_load, region_load

    kwargs = dict(young_modulus=E_Y, poisson_ratio=NU, density=RHO, rayleigh_mass=1.0, rayleigh_stiffness=1e-3,
                  lumped_mass=True, measured=["tip"], tracked=["tip"], pretension=0.1, tension_min=0.0,
                  tension_max=1.5, element="P2")
    mech = build_mechanical_model(coarse_trunk, **kwargs)
    qt = body_quadratic_tets(coarse_trunk)
    tip = coarse_trunk.markers[0].point
    for load in (point_load(mech), region_load(qt.nodes, mech.free_dofs, tip, 0.004)):
        assert load.shape == (mech.n, 3)
        # the resultant of the nodal forces is the force asked for, in each direction
        for a in range(3):
            assert load[a::3, :].sum(axis=0).A1 == pytest.approx(np.eye(3)[a], abs=1e-12)
