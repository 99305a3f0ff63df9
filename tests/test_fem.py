"""Stage ``assemble`` (FEM part): physics and mathematics checks (method.md §2)."""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import InputError
from softtrack_cli.fem.build import assemble_structure, build_mechanical_model, model_from_structure
from softtrack_cli.fem.cables import attach_cable, cable_length, cable_matrix, cable_row
from softtrack_cli.fem.elasticity import (
    assemble_stiffness,
    free_dofs_from_fixed_nodes,
    lame_parameters,
    shape_gradients,
)
from softtrack_cli.fem.mass import (
    assemble_mass,
    rayleigh_coefficients,
    rayleigh_damping_ratio,
)
from softtrack_cli.fem.modal import natural_frequencies, rayleigh_for_modes
from softtrack_cli.fem.outputs import (
    OutputCombination,
    OutputSpecError,
    UnknownOutputError,
    base_output_rows,
    build_output_matrix,
    parse_combination,
)
from softtrack_cli.mesh.box import beam_body, box_mesh
from softtrack_cli.mesh.quality import signed_volumes
from softtrack_cli.mesh.types import BodyMesh, Cable, Marker
from softtrack_cli.linsolve import factorize

E_Y, NU, RHO = 450e3, 0.45, 1070.0


def jittered_box(lx=0.1, ly=0.05, lz=0.04, cells=(4, 3, 3), amount=0.15, seed=0):
    """A box mesh whose interior nodes are moved randomly (by ``amount`` of a cell)."""
    nodes, tets = box_mesh(lx, ly, lz, *cells)
    h = np.array([lx / cells[0], ly / cells[1], lz / cells[2]])
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    interior = np.all((nodes > lo + 1e-12) & (nodes < hi - 1e-12), axis=1)
    rng = np.random.default_rng(seed)
    nodes = nodes.copy()
    nodes[interior] += amount * h * rng.uniform(-1, 1, size=(interior.sum(), 3))
    return nodes, tets, interior


def rigid_motions(nodes):
    """(3N, 6): three translations and three linearised rotations ω × x."""
    N = len(nodes)
    R = np.zeros((3 * N, 6))
    x = nodes - nodes.mean(axis=0)
    for a in range(3):
        R[a::3, a] = 1.0
    for k, w in enumerate(np.eye(3)):
        R[:, 3 + k] = np.cross(w, x).ravel()
    return R


# --- mesh ---------------------------------------------------------------------------------


def test_box_mesh_is_positive_conforming_and_fills_the_box():
    nodes, tets = box_mesh(0.3, 0.2, 0.1, 3, 2, 2)
    vol = signed_volumes(nodes, tets)
    assert np.all(vol > 0)
    assert vol.sum() == pytest.approx(0.3 * 0.2 * 0.1, rel=1e-12)
    faces = np.sort(tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert set(counts) <= {1, 2}  # no face shared by three elements
    nx, ny, nz = 3, 2, 2
    # Each boundary quad is cut into two triangles; all other faces are shared by two tets.
    assert (counts == 1).sum() == 2 * 2 * (nx * ny + ny * nz + nx * nz)


def test_shape_gradients_reproduce_linear_fields():
    nodes, tets, _ = jittered_box()
    grads, vol = shape_gradients(nodes, tets)
    assert np.allclose(grads.sum(axis=1), 0.0, atol=1e-9 * np.abs(grads).max())
    outer = np.einsum("eai,eaj->eij", nodes[tets], grads)  # Σ_a x_a ⊗ g_a = I
    assert np.allclose(outer, np.eye(3), atol=1e-12)


def test_inverted_element_is_reported():
    nodes, tets = box_mesh(1, 1, 1, 1, 1, 1)
    bad = tets.copy()
    bad[2, [0, 1]] = bad[2, [1, 0]]
    with pytest.raises(InputError, match="tetrahedron 2"):
        shape_gradients(nodes, bad)


# --- stiffness and mass -------------------------------------------------------------------


@pytest.mark.parametrize("nu", [0.0, 0.3, 0.45])
def test_patch_test_affine_field_gives_zero_interior_force(nu):
    nodes, tets, interior = jittered_box()
    K = assemble_stiffness(nodes, tets, E_Y, nu)
    rng = np.random.default_rng(1)
    a, B = rng.standard_normal(3), rng.standard_normal((3, 3))
    u = (a + nodes @ B.T).ravel()
    f = (K @ u).reshape(-1, 3)
    assert np.abs(f).max() > 0  # boundary nodes carry the traction of the constant stress
    assert np.abs(f[interior]).max() <= 1e-10 * np.abs(f).max()


def test_patch_stress_matches_hooke_law():
    """The boundary forces of a constant strain are the tractions σ·n of Hooke's law."""
    nodes, tets = box_mesh(1.0, 1.0, 1.0, 2, 2, 2)
    lam, mu = lame_parameters(E_Y, 0.3)
    eps = 1e-3
    u = np.zeros_like(nodes)
    u[:, 0] = eps * nodes[:, 0]  # uniaxial strain ε_xx
    f = (assemble_stiffness(nodes, tets, E_Y, 0.3) @ u.ravel()).reshape(-1, 3)
    right = np.isclose(nodes[:, 0], 1.0)
    assert f[right, 0].sum() == pytest.approx((lam + 2 * mu) * eps * 1.0, rel=1e-12)  # σ_xx · area
    top = np.isclose(nodes[:, 1], 1.0)
    assert f[top, 1].sum() == pytest.approx(lam * eps * 1.0, rel=1e-12)  # σ_yy · area


def test_unconstrained_stiffness_has_exactly_six_rigid_modes():
    nodes, tets, _ = jittered_box(cells=(3, 2, 2))
    K = assemble_stiffness(nodes, tets, E_Y, NU)
    assert abs(K - K.T).max() <= 1e-14 * abs(K).max()
    ev = np.linalg.eigvalsh(K.toarray())
    assert np.all(np.abs(ev[:6]) <= 1e-10 * ev[-1])
    assert ev[6] >= 1e-4 * ev[-1]
    R = rigid_motions(nodes)
    assert np.abs(K @ R).max() <= 1e-11 * abs(K).max() * np.abs(R).max()


@pytest.mark.parametrize("lumped", [False, True])
def test_mass_sums_to_density_times_volume_in_each_direction(lumped):
    nodes, tets, _ = jittered_box()
    M = assemble_mass(nodes, tets, RHO, lumped=lumped)
    volume = signed_volumes(nodes, tets).sum()
    for axis in range(3):
        e = np.zeros((len(nodes), 3))
        e[:, axis] = 1.0
        assert e.ravel() @ (M @ e.ravel()) == pytest.approx(RHO * volume, rel=1e-12)
    assert np.linalg.eigvalsh(M.toarray())[0] > 0


def test_lumped_mass_is_row_sum_of_consistent_mass():
    nodes, tets, _ = jittered_box()
    Mc = assemble_mass(nodes, tets, RHO)
    Ml = assemble_mass(nodes, tets, RHO, lumped=True)
    assert np.allclose(Ml.diagonal(), np.asarray(Mc.sum(axis=1)).ravel(), rtol=1e-12)
    assert Ml.nnz == Ml.shape[0]


def test_stiffness_and_mass_match_scikit_fem():
    skfem = pytest.importorskip("skfem")
    from skfem.helpers import dot
    from skfem.models.elasticity import linear_elasticity

    nodes, tets, _ = jittered_box()
    basis = skfem.Basis(skfem.MeshTet(nodes.T.copy(), tets.T.copy()), skfem.ElementVector(skfem.ElementTetP1()))
    lam, mu = lame_parameters(E_Y, NU)
    K_ref = skfem.asm(linear_elasticity(lam, mu), basis)

    @skfem.BilinearForm
    def mass(u, v, w):
        return RHO * dot(u, v)

    M_ref = skfem.asm(mass, basis)
    perm = np.empty(basis.N, dtype=np.int64)  # perm[3 node + axis] = skfem's DOF
    perm[3 * np.arange(len(nodes))[None, :] + np.arange(3)[:, None]] = basis.nodal_dofs
    K = assemble_stiffness(nodes, tets, E_Y, NU)
    M = assemble_mass(nodes, tets, RHO)
    assert abs(K - K_ref[perm][:, perm]).max() <= 1e-12 * abs(K).max()
    assert abs(M - M_ref[perm][:, perm]).max() <= 1e-12 * abs(M).max()


# --- cantilever against beam theory --------------------------------------------------------

BEAM_L, BEAM_W, BEAM_H = 0.2, 0.02, 0.02


def tip_deflection(cells, nu=0.0, load=1e-3):
    """Mean y-deflection of the free end of a clamped beam under a uniform shear load.

    Returns the FE deflection, Euler–Bernoulli ``P L³ / (3 E I)`` and Timoshenko
    ``P L³ / (3 E I) + P L / (κ G A)``, ``κ = 10 (1 + ν) / (12 + 11 ν)`` (rectangle).
    """
    body = beam_body(BEAM_L, BEAM_W, BEAM_H, cells=cells)
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=nu, density=RHO)
    # Consistent nodal loads of a uniform traction on the tip face: area / 3 per triangle.
    faces = body.tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3)
    on_tip = np.all(np.isclose(body.nodes[faces, 0], BEAM_L), axis=1)
    tri = faces[on_tip]
    x = body.nodes[tri]
    area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    weight = np.bincount(tri.ravel(), weights=np.repeat(area / 3, 3), minlength=len(body.nodes))
    weight /= weight.sum()
    f = np.zeros(3 * len(body.nodes))
    f[1::3] = load * weight
    u = factorize(s.K, spd=True).solve(f[s.free_dofs])
    q = np.zeros(3 * len(body.nodes))
    q[s.free_dofs] = u
    deflection = weight @ q[1::3]
    inertia = BEAM_H * BEAM_W**3 / 12
    shear = E_Y / (2 * (1 + nu))
    kappa = 10 * (1 + nu) / (12 + 11 * nu)
    eb = load * BEAM_L**3 / (3 * E_Y * inertia)
    timoshenko = eb + load * BEAM_L / (kappa * shear * BEAM_W * BEAM_H)
    return deflection, eb, timoshenko


def test_cantilever_tip_deflection_within_3_percent_and_converges_at_second_order():
    # ν = 0: beam theory is then the exact slender limit (no anticlastic curvature, no
    # Poisson constraint at the clamp); ν ≠ 0 is covered by the patch and skfem tests.
    # Bending is in y, refined in x and y; one cell in z is exact for ν = 0.
    errors = []
    for cells in [(20, 4, 1), (40, 8, 1), (80, 16, 1)]:
        d, eb, timo = tip_deflection(cells)
        errors.append(abs(d / timo - 1))
    assert errors[-1] <= 0.03
    assert errors[0] > errors[1] > errors[2]
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(rates >= 1.5), rates  # P1 displacement error O(h²)


@pytest.mark.slow
def test_cantilever_tip_deflection_fine_mesh_within_1_percent():
    d, eb, timo = tip_deflection((160, 32, 1))
    assert abs(d / timo - 1) <= 0.01


def test_cantilever_first_bending_frequency_within_5_percent_of_euler_bernoulli():
    body = beam_body(BEAM_L, BEAM_W, BEAM_H, cells=(80, 16, 1))
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=0.0, density=RHO)
    res = natural_frequencies(s.K, s.M, 1, return_modes=True)
    inertia = BEAM_H * BEAM_W**3 / 12
    f_eb = 1.875104**2 / (2 * np.pi) * np.sqrt(E_Y * inertia / (RHO * BEAM_W * BEAM_H * BEAM_L**4))
    assert res.frequencies_hz[0] == pytest.approx(f_eb, rel=0.05)
    shape = np.abs(res.modes[:, 0].reshape(-1, 3)).sum(axis=0)
    assert shape[1] > 5 * max(shape[0], shape[2])  # it is the bending mode in y


# --- modal analysis -----------------------------------------------------------------------


def test_modal_matches_dense_generalised_eigenproblem_and_rayleigh_ratios():
    import scipy.linalg as sla

    body = beam_body(cells=(6, 2, 2))
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=NU, density=RHO)
    a_m, a_k = 2.0, 1e-3
    res = natural_frequencies(s.K, s.M, 5, rayleigh_mass=a_m, rayleigh_stiffness=a_k, return_modes=True)
    ref = sla.eigh(s.K.toarray(), s.M.toarray(), eigvals_only=True)[:5]
    assert np.allclose(res.eigenvalues, ref, rtol=1e-9)
    w = 2 * np.pi * res.frequencies_hz
    assert np.allclose(res.damping_ratios, a_m / (2 * w) + a_k * w / 2, rtol=1e-12)
    phi = res.modes
    assert np.allclose(phi.T @ (s.M @ phi), np.eye(5), atol=1e-8)
    assert np.allclose(s.K @ phi, (s.M @ phi) * res.eigenvalues, rtol=1e-6, atol=1e-8 * abs(s.K).max())


def test_rayleigh_coefficients_give_the_ratio_at_both_frequencies():
    a_m, a_k = rayleigh_coefficients(0.07, 4.10, 14.97)
    assert rayleigh_damping_ratio(np.array([4.10, 14.97]), a_m, a_k) == pytest.approx([0.07, 0.07], rel=1e-12)
    assert rayleigh_damping_ratio(8.0, a_m, a_k) < 0.07  # below ζ between the two
    # The reference run of facts.md: a_M = 2.83 1/s, a_K = 1.17e-3 s.
    assert a_m == pytest.approx(2.83, abs=0.005) and a_k == pytest.approx(1.17e-3, abs=5e-6)
    a_m2, a_k2 = rayleigh_coefficients((0.05, 0.1), 2.0, 20.0)
    assert rayleigh_damping_ratio(np.array([2.0, 20.0]), a_m2, a_k2) == pytest.approx([0.05, 0.1])
    with pytest.raises(ValueError):
        rayleigh_coefficients(0.07, 5.0, 5.0)
    with pytest.raises(ValueError, match="negative"):
        rayleigh_coefficients((0.5, 0.001), 1.0, 100.0)


def test_rayleigh_for_modes_uses_the_bodys_own_modes():
    body = beam_body(cells=(6, 2, 2))
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=NU, density=RHO)
    a_m, a_k, modal = rayleigh_for_modes(s.K, s.M, 0.07, (1, 3))
    assert modal.damping_ratios[[0, 2]] == pytest.approx([0.07, 0.07], rel=1e-9)


# --- cables -------------------------------------------------------------------------------


def curved_cable_body():
    nodes, tets, _ = jittered_box(cells=(4, 3, 3))
    pts = np.array([[0.0, 0.02, 0.02], [0.03, 0.03, 0.015], [0.06, 0.015, 0.03], [0.09, 0.035, 0.01]])
    fixed = np.flatnonzero(np.isclose(nodes[:, 0], 0.0))
    return BodyMesh(nodes, tets, fixed, (Cable("c", pts),), (Marker("m", np.array([0.07, 0.02, 0.02])),))


def test_cable_row_matches_finite_differences_of_nonlinear_length():
    body = curved_cable_body()
    cable = attach_cable(body.nodes, body.tets, body.cables[0])
    row = cable_row(body.tets, cable, len(body.nodes)).toarray().ravel()
    eps = 1e-7
    grad = np.empty(3 * len(body.nodes))
    for i in range(grad.size):
        dq = np.zeros(grad.size)
        dq[i] = eps
        grad[i] = (cable_length(body.nodes, body.tets, cable, dq)
                   - cable_length(body.nodes, body.tets, cable, -dq)) / (2 * eps)
    assert np.abs(grad).max() > 0.1
    assert np.allclose(row, -grad, atol=1e-7)  # H = −∂L/∂q: shortening


def test_cable_force_does_work_tension_times_shortening():
    body = curved_cable_body()
    free = free_dofs_from_fixed_nodes(len(body.nodes), body.fixed_nodes)
    H, names, (cable,) = cable_matrix(body, free)
    assert names == ("c",) and H.shape == (1, free.size)
    rng = np.random.default_rng(3)
    dq = rng.standard_normal(free.size)
    tension = 2.5
    work = (H.T @ np.array([tension])) @ dq
    q = np.zeros(3 * len(body.nodes))
    eps = 1e-6
    q[free] = eps * dq
    shortening = -(cable_length(body.nodes, body.tets, cable, q) - cable_length(body.nodes, body.tets, cable, -q)) / (2 * eps)
    assert work == pytest.approx(tension * shortening, rel=1e-7)


def test_pulled_cable_shortens_and_bends_the_beam_towards_itself():
    body = beam_body(cells=(20, 4, 4), n_cables=4)
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=NU, density=RHO)
    H, names, _ = cable_matrix(body, s.free_dofs)
    q = factorize(s.K, spd=True).solve(H.T @ np.array([1.0, 0, 0, 0]))  # pull cable1 (+y side)
    delta = H @ q
    assert delta[0] > 0  # it shortens
    # Bending lengthens the far side, axial compression shortens all: the order follows
    # the distance to the pulled side; the mesh is mirror-symmetric in z, so the two side
    # cables (±z) move alike.
    assert delta[0] > delta[1] > delta[2]
    assert delta[1] == pytest.approx(delta[3], rel=1e-9)
    rows = base_output_rows(body, H, names, s.free_dofs)
    C, _ = build_output_matrix(["tip"], rows)
    tip = C @ q
    assert tip[1] > 0  # bends towards +y
    assert abs(tip[2]) <= 1e-9 * tip[1]  # and not out of its plane (mirror symmetry in z)


def test_square_beam_has_degenerate_bending_pairs():
    """The mirrored subdivision is isotropic enough that y- and z-bending coincide."""
    body = beam_body(cells=(20, 2, 2))
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=NU, density=RHO)
    f = natural_frequencies(s.K, s.M, 4).frequencies_hz
    assert f[1] == pytest.approx(f[0], rel=1e-8) and f[3] == pytest.approx(f[2], rel=1e-8)
    assert f[2] > 4 * f[0]  # second bending pair (Euler–Bernoulli ratio 6.27)


def test_cable_outside_body_is_reported():
    body = curved_cable_body()
    bad = BodyMesh(body.nodes, body.tets, body.fixed_nodes,
                   (Cable("out", np.array([[0, 0.02, 0.02], [0.5, 0.02, 0.02]])),), ())
    free = free_dofs_from_fixed_nodes(len(bad.nodes), bad.fixed_nodes)
    with pytest.raises(InputError, match="cable 'out'"):
        cable_matrix(bad, free)


# --- outputs ------------------------------------------------------------------------------


def test_marker_rows_interpolate_affine_fields_exactly():
    body = curved_cable_body()
    free = free_dofs_from_fixed_nodes(len(body.nodes), body.fixed_nodes)
    H, names, _ = cable_matrix(body, free)
    rows = base_output_rows(body, H, names, free)
    assert rows.names == ("m.x", "m.y", "m.z", "c")
    rng = np.random.default_rng(4)
    a, B = rng.standard_normal(3), rng.standard_normal((3, 3))
    u = (a + body.nodes @ B.T).ravel()
    C, out_names = build_output_matrix(["m"], rows)
    assert out_names == ("m.x", "m.y", "m.z")
    p = body.markers[0].point  # its element has no fixed node, so C sees all of u there
    assert np.allclose(C @ u[free], a + B @ p, rtol=1e-12, atol=1e-12)


def test_derived_rows_and_errors():
    body = beam_body(cells=(10, 2, 2), n_cables=4)
    s = assemble_structure(body, young_modulus=E_Y, poisson_ratio=NU, density=RHO)
    H, names, _ = cable_matrix(body, s.free_dofs)
    rows = base_output_rows(body, H, names, s.free_dofs)
    C, out = build_output_matrix(
        ["tip.x", "saddle = cable1 - cable2 + cable3 - cable4", "half = 0.5*saddle + 2 tip.y"], rows
    )
    assert out == ("tip.x", "saddle", "half")
    saddle = H[0] - H[1] + H[2] - H[3]
    assert abs(C[1] - saddle).max() < 1e-15
    tip_y = build_output_matrix(["tip.y"], rows)[0]
    assert abs(C[2] - (0.5 * saddle + 2 * tip_y)).max() < 1e-15
    combo = OutputCombination("d", (("cable1", 1.0), ("cable3", -1.0)))
    assert abs(build_output_matrix([combo], rows)[0] - (H[0] - H[2])).max() < 1e-15
    assert parse_combination("s = -1.5e-1 * a.x + b") == OutputCombination("s", (("a.x", -0.15), ("b", 1.0)))

    with pytest.raises(UnknownOutputError) as info:
        build_output_matrix(["tip", "cable9"], rows, context="measured")
    assert info.value.name == "cable9" and info.value.index == 1
    assert isinstance(info.value, KeyError) and isinstance(info.value, InputError)
    assert "cable9" in str(info.value) and "measured" in str(info.value)
    with pytest.raises(UnknownOutputError, match="tip.w"):
        build_output_matrix(["s = tip.w - cable1"], rows)
    for bad in ["s = cable1 cable2", "= cable1", "s = ", "s = cable1 - cable1"]:
        with pytest.raises(OutputSpecError):
            build_output_matrix([bad], rows)
    with pytest.raises(OutputSpecError, match="twice"):
        build_output_matrix(["tip", "tip.x"], rows)
    with pytest.raises(OutputSpecError, match="redefines"):
        build_output_matrix(["cable1 = cable2"], rows)


# --- the whole stage ----------------------------------------------------------------------


def test_build_mechanical_model_end_to_end():
    body = beam_body(cells=(10, 2, 2), n_cables=4)
    progress = []
    model = build_mechanical_model(
        body, young_modulus=E_Y, poisson_ratio=NU, density=RHO, rayleigh_mass=2.0,
        rayleigh_stiffness=1e-3, lumped_mass=True,
        measured=["tip", "cable1", "cable2", "cable3", "cable4"],
        tracked=["tip", "saddle = cable1 - cable2 + cable3 - cable4"],
        pretension=0.5, tension_min=0.0, tension_max=[5, 5, 5, 6],
        progress=lambda msg, frac: progress.append(frac),
    )
    fixed_dofs = set((3 * body.fixed_nodes[:, None] + np.arange(3)).ravel())
    assert not fixed_dofs & set(model.free_dofs)
    assert model.n == 3 * (len(body.nodes) - len(body.fixed_nodes)) == model.M.shape[0]
    assert model.m == 4 and model.cable_names == ("cable1", "cable2", "cable3", "cable4")
    assert model.C_m.shape == (7, model.n) and model.C_t.shape == (4, model.n)
    assert abs(model.D - (2.0 * model.M + 1e-3 * model.K)).max() <= 1e-15 * abs(model.D).max()
    assert model.M.nnz == model.n  # lumped
    assert np.array_equal(model.tension_max, [5, 5, 5, 6]) and np.all(model.pretension == 0.5)
    assert progress[-1] == 1.0 and all(b >= a for a, b in zip(progress, progress[1:]))
    np.linalg.cholesky(model.K.toarray())  # clamped: positive definite
    with pytest.raises(ValueError, match="tension"):
        model_from_structure(
            assemble_structure(body, young_modulus=E_Y, poisson_ratio=NU, density=RHO), body,
            rayleigh_mass=0, rayleigh_stiffness=0, measured=["tip"], tracked=["tip"],
            pretension=6.0, tension_min=0.0, tension_max=5.0,
        )


def test_output_errors_say_which_list():
    body = beam_body(cells=(4, 2, 2), n_cables=2)
    free = free_dofs_from_fixed_nodes(len(body.nodes), body.fixed_nodes)
    H, names, _ = cable_matrix(body, free)
    rows = base_output_rows(body, H, names, free)
    for specs, err in [(["tip", "s = cable1 cable2"], OutputSpecError), (["tip", "x"], UnknownOutputError)]:
        with pytest.raises(err) as info:
            build_output_matrix(specs, rows, context="tracked")
        assert info.value.context == "tracked" and info.value.index == 1
