"""The corotational mechanics and the nonlinear plant (method.md §10).

Invariance and consistency: rigid motions, energy, cable geometry and tangents against
finite differences; the large-deflection cantilever against the elastica; small motions
against the linear accurate plant; Newton's quadratic convergence; the energy lost in free
vibration against the generalised-α spectral radius.

Test bodies: clamped beams from ``mesh.box.beam_body`` (10 cm × 1 cm × 1 cm with 8 cells for
the dynamics, n = 96 DOFs; a 20 cm × 1 cm × 1 cm beam with 40 × 2 × 2 cells for the
cantilever), silicone-like material.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.integrate import solve_ivp
from scipy.linalg import polar
from scipy.optimize import brentq

from softtrack_cli.errors import InputError, NumericalError
from softtrack_cli.fem.build import build_mechanical_model
from softtrack_cli.fem.cables import attach_cable, cable_length
from softtrack_cli.fem.corotational import (
    CorotationalBody,
    CorotationalElasticity,
    gravity_load,
    linearised_model,
    polar_rotations,
    solve_equilibrium,
)
from softtrack_cli.fem.elasticity import assemble_stiffness, free_dofs_from_fixed_nodes, restrict
from softtrack_cli.fem.modal import rayleigh_for_modes
from softtrack_cli.mesh.box import beam_body, box_mesh
from softtrack_cli.mesh.types import BodyMesh
from softtrack_cli.model.loads import region_load
from softtrack_cli.simulate.loop_plants import FullOrderPlant
from softtrack_cli.simulate.nonlinear_plant import CorotationalPlant, CorotationalStepper, NewtonFailure
from softtrack_cli.model.plant import AccuratePlant

H = 0.04  # s
YOUNG, NU, RHO = 450e3, 0.45, 1070.0
TENSIONS = dict(pretension=0.05, tension_min=0.0, tension_max=0.5)  # N


def beam(pretension: float = 0.05, damping: bool = True):
    """(mesh, MechanicalModel at rest, CorotationalBody) of the 10 cm test beam."""
    mesh = beam_body(0.1, 0.01, 0.01, (8, 1, 1), n_cables=2, cable_points=4)
    kw = dict(young_modulus=YOUNG, poisson_ratio=NU, density=RHO, lumped_mass=False,
              measured=["tip.x", "tip.y", "cable1", "cable2"], tracked=["tip.x", "tip.y"],
              pretension=pretension, tension_min=0.0, tension_max=0.5)
    m0 = build_mechanical_model(mesh, rayleigh_mass=0.0, rayleigh_stiffness=0.0, **kw)
    a_M, a_K = (rayleigh_for_modes(m0.K, m0.M, 0.07)[:2] if damping else (0.0, 0.0))
    mech = build_mechanical_model(mesh, rayleigh_mass=a_M, rayleigh_stiffness=a_K, **kw)
    body = CorotationalBody.from_mesh(mesh, mech.free_dofs, young_modulus=YOUNG, poisson_ratio=NU, density=RHO)
    return mesh, mech, body


@pytest.fixture(scope="module")
def test_beam():
    return beam()


def rotation(axis, angle) -> np.ndarray:
    """Rodrigues' rotation matrix."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def free_body(mesh: BodyMesh) -> CorotationalBody:
    """The same body with no fixed node (all DOFs free)."""
    free = np.arange(3 * len(mesh.nodes))
    return CorotationalBody.from_mesh(mesh, free, young_modulus=YOUNG, poisson_ratio=NU, density=RHO)


def bent_field(mesh: BodyMesh, free: np.ndarray, angle: float) -> np.ndarray:
    """A displacement that bends the beam about z by ``angle`` at its tip (a circular arc)."""
    X = mesh.nodes
    L = X[:, 0].max()
    kappa = angle / L
    s, y = X[:, 0], X[:, 1] - X[:, 1].mean()
    r = 1.0 / kappa
    x_new = (r - y) * np.sin(s * kappa)
    y_new = r - (r - y) * np.cos(s * kappa) + X[:, 1].mean()
    u = np.column_stack([x_new - X[:, 0], y_new - X[:, 1], np.zeros(len(X))]).ravel()
    return u[free]


# ----------------------------------------------------------------------------------------
# Element kinematics
# ----------------------------------------------------------------------------------------
def test_polar_rotations_match_the_polar_decomposition_and_stay_proper_when_inverted():
    rng = np.random.default_rng(0)
    P = 50
    F = np.empty((P, 3, 3))
    for p in range(P):
        Q = rotation(rng.standard_normal(3), rng.uniform(0, np.pi))
        S = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
        F[p] = Q @ (S @ S.T)  # a rotation times an SPD stretch
    R, det = polar_rotations(np.moveaxis(F, 0, 2))
    R = np.moveaxis(R, 2, 0)
    for p in range(P):
        R_ref, _ = polar(F[p])  # scipy: F = U P (right polar)
        assert np.allclose(R[p], R_ref, atol=1e-12)
    # inverted: a reflection of an SPD stretch; the rotation stays proper and RᵀF symmetric
    Fi = F.copy()
    Fi[:, :, 0] *= -1.0
    R, det = polar_rotations(np.moveaxis(Fi, 0, 2))
    R = np.moveaxis(R, 2, 0)
    assert np.all(det < 0)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-12)
    S = R.transpose(0, 2, 1) @ Fi
    assert np.allclose(S, S.transpose(0, 2, 1), atol=1e-12)


def test_rest_tangents_are_the_linear_stiffness(test_beam):
    mesh, mech, body = test_beam
    K = restrict(assemble_stiffness(mesh.nodes, mesh.tets, YOUNG, NU), mech.free_dofs)
    zero = np.zeros(body.n)
    el = body.elasticity
    scale = abs(K).max()
    assert abs(el.rotated_stiffness(zero) - K).max() <= 1e-12 * scale
    assert abs(el.tangent(zero) - K).max() <= 1e-12 * scale
    u = 1e-9 * np.random.default_rng(1).standard_normal(body.n)
    f, _ = el.forces(u)
    assert np.linalg.norm(f[:, 0] - K @ u) <= 1e-6 * np.linalg.norm(K @ u)


def test_rigid_motion_of_a_free_body_has_no_force_and_keeps_the_cables(test_beam):
    mesh = test_beam[0]
    body = free_body(mesh)
    X = mesh.nodes
    for axis, angle in (((0, 0, 1), 0.7), ((1, 2, 3), 2.5)):
        Q = rotation(axis, angle)
        p0 = mesh.cables[0].points[0]  # rotate about cable1's pulling point
        x = (X - p0) @ Q.T + p0
        u = (x - X).ravel()
        f, state = body.elasticity.forces(u)
        K_scale = abs(body.elasticity.rotated_stiffness(np.zeros(body.n))).max()
        assert np.abs(f).max() <= 1e-10 * K_scale * np.abs(u).max()
        assert abs(body.elasticity.energy(u)[0]) <= 1e-18
        assert np.allclose(np.stack([state.R[:, :, e, 0] for e in range(3)]), Q, atol=1e-12)
        lengths = body.cables.lengths(u)[:, 0]
        assert lengths[0] == pytest.approx(body.cables.rest_lengths[0], rel=1e-12)
        # the attached part of every cable (all segments but the one from the motor) keeps its length
        d = body.cables.rest_segments + np.asarray(body.cables.segment_map @ u).reshape(-1, 3)
        first = np.r_[True, np.diff(body.cables.cable_of_segment) != 0]
        assert np.allclose(np.linalg.norm(d, axis=1)[~first],
                           np.linalg.norm(body.cables.rest_segments, axis=1)[~first], rtol=1e-12)
        # a translation moves nothing either
        f_t, _ = body.elasticity.forces(u + np.tile([0.01, -0.02, 0.005], len(X)))
        assert np.abs(f_t).max() <= 1e-10 * K_scale * np.abs(u).max()


def test_internal_force_is_the_gradient_of_the_energy(test_beam):
    mesh, mech, body = test_beam
    el = body.elasticity
    rng = np.random.default_rng(2)
    u = bent_field(mesh, mech.free_dofs, 1.0) + 1e-4 * rng.standard_normal(body.n)  # ~57° at the tip
    f, _ = el.forces(u)
    for _ in range(3):
        d = rng.standard_normal(body.n)
        eps = 1e-7
        fd = (el.energy(u + eps * d)[0] - el.energy(u - eps * d)[0]) / (2 * eps)
        assert fd == pytest.approx(f[:, 0] @ d, rel=1e-6)


def test_cable_force_is_the_gradient_of_tension_times_length(test_beam):
    mesh, mech, body = test_beam
    rng = np.random.default_rng(3)
    u = bent_field(mesh, mech.free_dofs, 0.8) + 1e-4 * rng.standard_normal(body.n)
    lam = np.array([0.3, 0.7])
    f = body.cables.forces(u, lam)[:, 0]
    for _ in range(3):
        d = rng.standard_normal(body.n)
        eps = 1e-7
        fd = lam @ (body.cables.lengths(u + eps * d) - body.cables.lengths(u - eps * d))[:, 0] / (2 * eps)
        assert -fd == pytest.approx(f @ d, rel=1e-6)  # the cable pulls: force −λ ∂ℓ/∂u
    # H(u) is minus the length's derivative; at rest it is the linear model's H
    assert abs(body.cables.jacobian(np.zeros(body.n)) - mech.H).max() <= 1e-12
    # the shortening output matches the project's cable_length on the full displacement
    full = np.zeros(3 * len(mesh.nodes))
    full[mech.free_dofs] = u
    att = attach_cable(mesh.nodes, mesh.tets, mesh.cables[1])
    assert body.cables.lengths(u)[1, 0] == pytest.approx(cable_length(mesh.nodes, mesh.tets, att, full), rel=1e-13)


def test_full_tangent_is_the_derivative_of_the_force(test_beam):
    mesh, mech, body = test_beam
    rng = np.random.default_rng(4)
    u = bent_field(mesh, mech.free_dofs, 1.2) + 1e-4 * rng.standard_normal(body.n)
    lam = np.array([0.4, 0.1])
    K = body.static_tangent(u, lam)
    assert abs(K - K.T).max() <= 1e-12 * abs(K).max()
    K_R = body.elasticity.rotated_stiffness(u)
    for _ in range(3):
        d = rng.standard_normal(body.n)
        eps = 1e-6
        rp = body.static_residual(u + eps * d, lam)[0][:, 0]
        rm = body.static_residual(u - eps * d, lam)[0][:, 0]
        fd = (rp - rm) / (2 * eps)
        assert np.linalg.norm(fd - K @ d) <= 1e-6 * np.linalg.norm(K @ d)
        # the rotated stiffness alone (SOFA's tangent) is not the derivative at a large rotation
        assert np.linalg.norm(fd - K_R @ d) > 1e-3 * np.linalg.norm(K @ d)


def test_gravity_load_is_the_weight():
    nodes, tets = box_mesh(0.1, 0.02, 0.03, 4, 2, 2)
    g = np.array([0.0, 0.0, -9.81])
    f = gravity_load(nodes, tets, RHO, g, np.arange(3 * len(nodes)))
    total = f.reshape(-1, 3).sum(axis=0)
    assert np.allclose(total, RHO * 0.1 * 0.02 * 0.03 * g, rtol=1e-12)


# ----------------------------------------------------------------------------------------
# Statics: the equilibrium, quadratic convergence, the elastica
# ----------------------------------------------------------------------------------------
def test_equilibrium_and_the_linearised_model(test_beam):
    mesh, mech, body = test_beam
    eq = solve_equilibrium(body, mech.pretension)
    r = body.static_residual(eq.u, mech.pretension)[0][:, 0]
    assert np.linalg.norm(r) <= 1e-9 * np.linalg.norm(body.cables.forces(eq.u, mech.pretension))
    assert np.abs(eq.u).max() > 1e-6  # the pretension shortens the beam
    lin = linearised_model(body, mech, eq)
    assert lin.equilibrium is not None and np.array_equal(lin.equilibrium, eq.u)
    # its K is the derivative of the static residual at u0
    d = np.random.default_rng(5).standard_normal(body.n)
    eps = 1e-7
    fd = (body.static_residual(eq.u + eps * d, mech.pretension)[0] - body.static_residual(eq.u - eps * d, mech.pretension)[0])[:, 0] / (2 * eps)
    assert np.linalg.norm(fd - lin.K @ d) <= 1e-6 * np.linalg.norm(lin.K @ d)
    # without pretension the equilibrium is rest and the model is the rest model
    mesh0, mech0, body0 = beam(pretension=0.0)
    eq0 = solve_equilibrium(body0, mech0.pretension)
    lin0 = linearised_model(body0, mech0, eq0)
    for name in ("K", "D", "H", "C_m", "C_t"):
        A, B = getattr(lin0, name), getattr(mech0, name)
        assert abs(A - B).max() <= 1e-12 * abs(B).max(), name


def test_newton_with_the_full_tangent_converges_quadratically(test_beam):
    mesh, mech, body = test_beam
    lam = np.array([1.0, 0.0])  # one cable pulled hard: the tip moves by 9 % of the length
    u = np.zeros(body.n)
    norms = []
    for _ in range(12):
        r, total, state = body.static_residual(u, lam)
        norms.append(np.linalg.norm(r) / np.linalg.norm(total))
        if norms[-1] < 1e-13:
            break
        u = u - spla.spsolve(body.static_tangent(u, lam, state).tocsc(), r[:, 0])
    assert norms[-1] < 1e-12
    assert np.linalg.norm(body.marker_rows @ u) > 0.05 * 0.1
    # observed order p = log(r_{k+1}/r_k) / log(r_k/r_{k−1}) in the asymptotic range (the
    # first of the three below 0.2, the last above rounding)
    orders = [np.log(norms[i + 1] / norms[i]) / np.log(norms[i] / norms[i - 1])
              for i in range(1, len(norms) - 1)
              if norms[i - 1] < 0.2 and norms[i + 1] > 1e-11]
    assert len(orders) >= 2, norms
    assert min(orders) > 1.8, (norms, orders)
    # with the rest tangent (modified Newton) the same problem converges linearly at best
    u2 = np.zeros(body.n)
    lu = spla.splu(body.static_tangent(np.zeros(body.n), lam).tocsc())
    m = []
    for _ in range(8):
        r, total, _ = body.static_residual(u2, lam)
        m.append(np.linalg.norm(r) / np.linalg.norm(total))
        u2 = u2 - lu.solve(r[:, 0])
    assert m[-1] > 1e-8 and m[-1] / m[-2] > 0.01


def elastica_tip(alpha: float) -> tuple[float, float]:
    """Tip of an inextensible cantilever under a dead transverse tip load, per unit length.

    ``θ'' = −α cos θ`` (α = P L²/EI), ``θ(0) = 0``, ``θ'(1) = 0``; returns ``(x(1), y(1))`` with
    the load along −y. Solved by shooting on ``θ'(0)`` (scipy's solve_ivp and brentq).
    """
    def shoot(k0, full=False):
        sol = solve_ivp(lambda s, z: [z[1], -alpha * np.cos(z[0]), np.cos(z[0]), -np.sin(z[0])],
                        (0.0, 1.0), [0.0, k0, 0.0, 0.0], rtol=1e-12, atol=1e-14)
        return sol.y[:, -1] if full else sol.y[1, -1]

    k0 = brentq(shoot, 1e-9, alpha)
    end = shoot(k0, full=True)
    return float(end[2]), float(end[3])


def test_large_deflection_of_a_cantilever_follows_the_elastica():
    L, b = 0.2, 0.01
    mesh = beam_body(L, b, b, (40, 2, 2), n_cables=2, cable_points=2)
    E, nu = 1.0e6, 0.3
    free = free_dofs_from_fixed_nodes(len(mesh.nodes), mesh.fixed_nodes)
    body = CorotationalBody.from_mesh(mesh, free, young_modulus=E, poisson_ratio=nu, density=RHO)
    load = region_load(mesh.nodes, free, mesh.markers[0].point, 0.75 * b)  # the end face, (n, 3)
    # the mesh's own bending stiffness, from its linear response to a small load (P1
    # tetrahedra are stiffer than the beam theory's EI; the elastica is given the mesh's)
    assert 1.0 < assert_follows_the_elastica(body, load, L) / (E * b**4 / 12) < 2.5  # P1 locking on 2 × 2 cells


def assert_follows_the_elastica(body, load, L: float) -> float:
    """Load a cantilever's end face (``load``, (n, 3): the face's nodal weights) so that the
    elastica's tip drops by about 43 % of the length ``L`` (P L²/EI = 1.6, EI the mesh's own,
    from its linear response to a small load) and check the corotational equilibrium's tip
    against the elastica to 2 %, and that the linear model is far off there (it misses the
    shortening and overshoots). Returns the mesh's EI, N m²."""
    K = body.elasticity.rotated_stiffness(np.zeros(body.n))
    P0 = 1e-6
    tip_rows = body.marker_rows
    dy_lin = (tip_rows @ spla.spsolve(K.tocsc(), load @ np.array([0.0, -P0, 0.0])))[1]
    EI = P0 * L**3 / (3 * abs(dy_lin))
    alpha = 1.6  # P L²/EI: the tip drops by ~43 % of the length
    P = alpha * EI / L**2
    eq = solve_equilibrium(body, np.zeros(body.m), load=load @ np.array([0.0, -P, 0.0]))
    tip = tip_rows @ eq.u
    x1, y1 = elastica_tip(alpha)
    expected = np.array([L * (x1 - 1.0), L * y1])
    assert 0.3 < -expected[1] / L < 0.5
    err = np.linalg.norm(tip[:2] - expected) / np.linalg.norm(expected)
    assert err < 0.02, (tip, expected)
    lin = tip_rows @ spla.spsolve(K.tocsc(), load @ np.array([0.0, -P, 0.0]))
    assert np.linalg.norm(lin[:2] - expected) / np.linalg.norm(expected) > 0.2
    return EI


# ----------------------------------------------------------------------------------------
# Dynamics: small motions are the linear plant
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_motion(test_beam):
    mesh, mech, body = test_beam
    eq = solve_equilibrium(body, mech.pretension)
    lin = linearised_model(body, mech, eq)
    G = lin.C_m @ spla.spsolve(lin.K.tocsc(), lin.H.T.toarray())  # static gain, (p_m, m)
    return mesh, mech, body, eq, lin, np.asarray(G)


def _pair(body, lin, eq, substeps=5):
    nl = CorotationalPlant.build(body, lin, H, substeps=substeps, equilibrium=eq)
    ac = FullOrderPlant.accurate(lin, H, substeps=substeps, input_jump="filtered", threads=1)
    return nl, ac


def _run(plant, inputs, gain=None):
    """Outputs (T+1, p) of a plant under an input sequence (T, m), optionally in a loop
    ``u = u_k − gain · y_m`` (a fixed output feedback)."""
    state = plant.initial()
    ys = [np.concatenate(plant.outputs(state))]
    for uk in inputs:
        ym, _ = plant.outputs(state)
        u = uk if gain is None else uk - gain @ ym
        state = plant.step(state, u)
        ys.append(np.concatenate(plant.outputs(state)))
    return np.array(ys)


@pytest.mark.parametrize("kind", ["impulse", "step", "closed-loop"])
def test_small_motions_are_the_linear_accurate_plant(small_motion, kind):
    mesh, mech, body, eq, lin, G = small_motion
    L = 0.1
    T = 40
    gain = None
    base = np.zeros((T, 2))
    if kind == "impulse":
        base[0, 0] = 1.0
    elif kind == "step":
        base[:, 0] = 1.0
    else:  # a fixed feedback on the cable displacements (rows 2, 3 of y_m), a step reference
        base[:, 0] = 1.0
        gain = np.zeros((2, 4))
        gain[0, 2] = gain[1, 3] = 0.3 / np.abs(G[2:, :]).max()  # 30 % of the static loop gain
    diffs = {}
    for amplitude in (1e-6, 4e-6):  # the largest tip coordinate as a fraction of the length
        nl, ac = _pair(body, lin, eq)
        y_ac = _run(ac, base, gain)
        scale = amplitude * L / np.abs(y_ac[:, :2]).max()
        y_ac = _run(ac, scale * base, gain)
        y_nl = _run(nl, scale * base, gain)
        assert np.abs(y_ac[:, :2]).max() == pytest.approx(amplitude * L, rel=1e-9)
        diffs[amplitude] = np.abs(y_nl - y_ac).max() / np.abs(y_ac).max()
        assert nl.stepper.stats.refactorisations == 0
    # what is left is the nonlinearity, ~ the amplitude itself: it grows in proportion to
    # it, and the plants agree to rounding in the limit of zero amplitude
    assert diffs[1e-6] < 1.5e-6, diffs
    assert 3.9 < diffs[4e-6] / diffs[1e-6] < 4.1, diffs
    intercept = (4 * diffs[1e-6] - diffs[4e-6]) / 3
    assert abs(intercept) < 1e-8, diffs


def test_the_nonlinear_plant_rests_at_its_equilibrium(small_motion):
    mesh, mech, body, eq, lin, G = small_motion
    nl = CorotationalPlant.build(body, mech, H, equilibrium=eq)
    state = nl.initial()
    for _ in range(5):
        state = nl.step(state, np.zeros(2))
    ym, yt = nl.outputs(state)
    assert np.abs(ym).max() <= 1e-12 * 0.1
    assert np.abs(state.v).max() <= 1e-9


# ----------------------------------------------------------------------------------------
# Dynamics: dissipation only as ρ∞ predicts
# ----------------------------------------------------------------------------------------
def test_undamped_free_vibration_loses_energy_as_the_spectral_radius_says():
    mesh, mech, body = beam(pretension=0.0, damping=False)
    w2, V = sla.eigh(mech.K.toarray(), mech.M.toarray())
    omega, phi = np.sqrt(w2[0]), V[:, 0]
    h = 3.0 / omega  # one substep, ωΔt = 3: generalised-α dissipates 2.5 % of the energy per step

    def energy(s):
        return 0.5 * s.v[:, 0] @ (mech.M @ s.v[:, 0]) + body.elasticity.energy(s.u)[0]

    def slope(rho_inf, tip_amplitude, steps):
        """d log E / d step past the spurious root's decay (10 steps), first mode at rest."""
        stepper = CorotationalStepper(body, mech.M, (0.0, 0.0), np.zeros(2), h, substeps=1, rho_inf=rho_inf)
        amp = tip_amplitude * 0.1 / np.abs(mech.C_m[:2] @ phi).max()
        state = stepper.initial_state(np.concatenate([np.zeros(stepper.n), amp * phi]))
        E = [energy(state)]
        for _ in range(steps):
            state = stepper.step(state, np.zeros(2))
            E.append(energy(state))
        return np.polyfit(np.arange(10, steps + 1), np.log(E[10:]), 1)[0]

    # the spectral radius of the linear generalised-α at ωΔt (the one-DOF amplification matrix)
    one = AccuratePlant(sp.csr_matrix([[1.0]]), sp.csr_matrix([[0.0]]), sp.csr_matrix([[omega**2]]),
                        sp.csr_matrix([[1.0]]), h, substeps=1, rho_inf=0.8, threads=1)
    rho = np.max(np.abs(np.linalg.eigvals(np.column_stack([one.period_map(e) for e in np.eye(3)]))))
    assert rho < 0.99
    assert slope(0.8, 1e-5, 80) == pytest.approx(2 * np.log(rho), rel=0.01)
    # at 1e-3 of the length the corotational coupling hands energy to stiffer modes, which
    # generalised-α damps harder (9 % more loss here); the mechanics itself loses nothing:
    # with ρ∞ = 1 (the trapezoidal rule) the energy stays
    assert abs(slope(1.0, 1e-3, 40)) < 0.02 * abs(2 * np.log(rho))


# ----------------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------------
def test_body_and_model_that_do_not_match_are_refused(test_beam):
    mesh, mech, body = test_beam
    other = beam_body(0.1, 0.01, 0.01, (6, 1, 1), n_cables=2, cable_points=4)
    free = free_dofs_from_fixed_nodes(len(other.nodes), other.fixed_nodes)
    wrong = CorotationalBody.from_mesh(other, free, young_modulus=YOUNG, poisson_ratio=NU, density=RHO)
    with pytest.raises(InputError, match="DOFs"):
        CorotationalPlant.build(wrong, mech, H)
    with pytest.raises(InputError, match="P1"):
        CorotationalElasticity.from_mesh(mesh.nodes, np.zeros((3, 10), dtype=int), mech.free_dofs, YOUNG, NU)


def test_a_newton_failure_names_the_time_and_the_element(test_beam):
    mesh, mech, body = test_beam
    nl = CorotationalPlant.build(body, mech, H)
    state = nl.initial()
    with pytest.raises(NewtonFailure) as info:
        for _ in range(20):
            state = nl.step(state, np.array([5e4, 0.0]))  # 50 kN on a 1 cm silicone beam
    err = info.value
    assert isinstance(err, NumericalError) and err.exit_code == 3
    assert 0.0 <= err.time < 20 * H
    assert 0 <= err.element < len(mesh.tets)
    assert f"t = {err.time:.4f} s" in str(err) and f"element {err.element}" in str(err)


# ----------------------------------------------------------------------------------------
# Stage assemble: gravity and the linearisation at the equilibrium
# ----------------------------------------------------------------------------------------
def _assemble(tmp_path, extra: str, name: str):
    import shutil
    from pathlib import Path

    from softtrack_cli.artifacts import open_artifact
    from softtrack_cli.cli import main

    config = tmp_path / f"{name}.yaml"
    text = (Path(__file__).resolve().parents[1] / "configs" / "beam.yaml").read_text()
    config.write_text(text.replace("  actuation:\n", extra + "  actuation:\n"))
    out = tmp_path / name
    for stage in ("mesh", "assemble"):
        with pytest.raises(SystemExit) as info:
            main([stage, str(config), "--out", str(out), "-q"])
        if info.value.code:
            return info.value.code, None
    return 0, (open_artifact(out / "model.h5", "assemble"), open_artifact(out / "mesh.h5", "mesh"))


def test_assemble_linearises_at_the_equilibrium_under_gravity(tmp_path):
    from softtrack_cli.codecs.model import sampled_from_artifact

    from softtrack_cli.codecs.mesh import body_from_payload

    code, (rest, _) = _assemble(tmp_path, "", "rest")
    assert code == 0 and "equilibrium" not in rest.keys()  # the default model is unchanged
    code, (art, mesh_art) = _assemble(tmp_path, "  gravity: [0.0, 0.0, -9.81]\n", "gravity")
    assert code == 0
    mech = sampled_from_artifact(art).mech
    mech0 = sampled_from_artifact(rest).mech
    assert mech.equilibrium is not None and mech.equilibrium.shape == (mech.n,)
    tip = mech0.C_m[:3] @ mech.equilibrium  # the marker rows do not depend on the state
    assert tip[2] < -0.1 * 0.1  # the beam sags by more than 10 % of its length
    assert abs(mech.K - mech0.K).max() > 1e-2 * abs(mech0.K).max()
    # the linear model is the tangent there: the equilibrium's response to 0.1 % more gravity
    # is its static response to the extra weight, to first order
    mesh = body_from_payload(mesh_art)
    eps = 1e-3
    heavier = CorotationalBody.from_mesh(mesh, mech.free_dofs, young_modulus=YOUNG, poisson_ratio=NU,
                                         density=RHO, gravity=[0.0, 0.0, -9.81 * (1 + eps)])
    moved = solve_equilibrium(heavier, mech.pretension, start=mech.equilibrium).u - mech.equilibrium
    predicted = spla.spsolve(mech.K.tocsc(), eps / (1 + eps) * heavier.weight)
    assert np.linalg.norm(moved - predicted) < 5 * eps * np.linalg.norm(moved)
    code, _ = _assemble(tmp_path, "  gravity: [0.0, 0.0, -9.81]\n  linearisation: rest\n", "bad")
    assert code == 2


def test_batched_trajectories_are_the_single_ones(small_motion):
    """Several trajectories integrated together give each one's own run to within Newton's
    tolerance (a lone trajectory refactorises its own matrix, batched ones share one, so the
    iterations differ; the integrator does not)."""
    mesh, mech, body, eq, lin, G = small_motion
    rng = np.random.default_rng(7)
    U = np.repeat(rng.uniform(-0.05, 0.3, (6, 2, 3)), 4, axis=0)  # (24, 2, 3): holds of 4 periods
    plant = CorotationalPlant.build(body, mech, H, equilibrium=eq)
    together = list(plant.iterate(U))
    for c in range(3):
        alone = list(CorotationalPlant.build(body, mech, H, equilibrium=eq).iterate(U[:, :, c]))
        for (x, ym, yt), (x1, ym1, yt1) in zip(together, alone):
            scale = max(np.abs(ym1).max(), 1e-12)
            # NEWTON_RTOL = 3e-5 per substep accumulates to ~1e-4 of the motion over a run (the
            # trunk's 5 mm point to point: 5e-4 mm), and the two runs iterate differently
            assert np.abs(ym[:, c] - ym1[:, 0]).max() <= 5e-4 * scale
    # the outputs of the deformed body: the cable rows are the shortening from the equilibrium
    x, ym, yt = together[-1]
    u = eq.u[:, None] + x[mech.n:]
    short = body.cables.lengths(eq.u)[:, 0][:, None] - body.cables.lengths(u)
    assert np.allclose(ym[2:], short, rtol=1e-12, atol=1e-15)
