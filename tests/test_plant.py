"""The accurate plant (method.md §8): low-mode damping, stiff-mode dissipation, 2nd order."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.model.plant import (
    AccuratePlant,
    ParameterError,
    PlantState,
    generalized_alpha_parameters,
)

H_STEP = 0.04  # s, the paper's 25 Hz control period (Nyquist 12.5 Hz)
FREQS_HZ = np.array([4.0, 8.0, 12.0, 30.0, 150.0, 1.0e3, 5.0e3, 1.47e4, 4.0e4])


def rayleigh_for(zeta: float, f1: float, f2: float) -> tuple[float, float]:
    """(a_M, a_K) with damping ratio ``zeta`` at f1 and f2 (Hz): ζ(ω) = a_M/(2ω) + a_K ω/2."""
    w1, w2 = 2 * np.pi * f1, 2 * np.pi * f2
    A = np.array([[1 / (2 * w1), w1 / 2], [1 / (2 * w2), w2 / 2]])
    a_M, a_K = np.linalg.solve(A, [zeta, zeta])
    return float(a_M), float(a_K)


def known_modes_model(m: int = 2, seed: int = 0):
    """A small model whose modes are known exactly: K φ_i = ω_i² M φ_i with ω_i = 2π FREQS_HZ.

    ``M`` is diagonal (lumped), ``K = M^{1/2} Q Ω² Qᵀ M^{1/2}`` with a random orthogonal
    ``Q``, so ``Φ = M^{-1/2} Q`` is M-orthonormal; Rayleigh damping gives ζ = 0.07 at 4 and
    12 Hz, hence the stiff modes are overdamped (as in the FEM model).
    """
    rng = np.random.default_rng(seed)
    n = FREQS_HZ.size
    mass = 0.5 + rng.random(n)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    sq = np.sqrt(mass)
    omega = 2 * np.pi * FREQS_HZ
    K = (sq[:, None] * (Q * omega**2) @ Q.T) * sq[None, :]
    K = 0.5 * (K + K.T)
    a_M, a_K = rayleigh_for(0.07, 4.0, 12.0)
    M = np.diag(mass)
    D = a_M * M + a_K * K
    Phi = Q / sq[:, None]
    H = rng.standard_normal((m, n))
    zeta = a_M / (2 * omega) + a_K * omega / 2
    return sp.csr_matrix(M), sp.csr_matrix(D), sp.csr_matrix(K), H, Phi, omega, zeta


def prony_pole(y: np.ndarray, h: float) -> tuple[float, float]:
    """Fit y_{k+1} = c1 y_k + c2 y_{k-1} (a sampled damped cosine) → (ζ, ω_n in rad/s)."""
    Y = np.column_stack([y[1:-1], y[:-2]])
    c1, c2 = np.linalg.lstsq(Y, y[2:], rcond=None)[0]
    z = np.roots([1.0, -c1, -c2])
    z = z[np.argmax(z.imag)]
    s = np.log(z) / h
    return -s.real / abs(s), abs(s)


@pytest.fixture(scope="module")
def model():
    return known_modes_model()


@pytest.fixture(scope="module")
def plant(model):
    M, D, K, H, *_ = model
    return AccuratePlant(M, D, K, H, H_STEP, substeps=10, rho_inf=0.8, backend="splu")


@pytest.mark.parametrize("mode", [0, 2])  # 4 Hz and 12 Hz (0.96 × Nyquist)
def test_free_decay_matches_continuous_damping(model, plant, mode):
    """Free decay of one mode, sampled every h: ζ within 2 % and ω_n within 1 % (§8)."""
    M, D, K, H, Phi, omega, zeta = model
    n = plant.n
    x0 = np.concatenate([np.zeros(n), Phi[:, mode]])
    T = 60 if mode == 0 else 30
    states = plant.simulate(x0, np.zeros((T, plant.m, 1)))
    y = Phi[:, mode] @ (M @ states[:, n:, 0].T)  # modal coordinate φᵀ M q
    # the sampled decay is one mode: the other modal coordinates stay zero
    others = np.delete(Phi, mode, axis=1).T @ (M @ states[:, n:, 0].T)
    assert np.abs(others).max() < 1e-8 * np.abs(y).max()  # rounding, cond(K) ≈ 1e8
    zeta_eff, omega_eff = prony_pole(y[1:], H_STEP)  # skip the start-up of the spurious root
    assert abs(zeta_eff - zeta[mode]) / zeta[mode] < 0.02
    assert abs(omega_eff - omega[mode]) / omega[mode] < 0.01
    # the continuous pole, for contrast: backward Euler at h would be far off (ζ ≈ 0.46 at 4 Hz)


def dense_period_map(plant: AccuratePlant) -> np.ndarray:
    return plant.period_map(np.eye(plant.n_internal))


def test_period_map_spectrum(model, plant):
    """Eigenvalues of the one-period map Φ: the low modes at exp(s h), the stiff part < 0.5."""
    M, D, K, H, Phi, omega, zeta = model
    lam = np.linalg.eigvals(dense_period_map(plant))
    # exact discrete poles of the lightly damped modes below Nyquist
    low = np.flatnonzero(omega * H_STEP < np.pi)
    matched = []
    for i in low:
        s = -zeta[i] * omega[i] + 1j * omega[i] * np.sqrt(1 - zeta[i] ** 2)
        for z_exact in (np.exp(s * H_STEP), np.exp(np.conj(s) * H_STEP)):
            j = int(np.argmin(np.abs(lam - z_exact)))
            s_eff = np.log(lam[j]) / H_STEP
            assert abs(-s_eff.real / abs(s_eff) - zeta[i]) / zeta[i] < 0.02
            matched.append(j)
    rest = np.delete(lam, matched)
    assert rest.size == 3 * plant.n - 2 * low.size
    # everything else (stiff, overdamped FEM-like modes and the spurious third root) is damped
    assert np.abs(rest).max() < 0.5
    # Mode by mode: in modal coordinates (φ_i in v, q and ã) Φ is block diagonal (Rayleigh
    # damping decouples the modes and the integrator keeps them decoupled); the 3×3 block
    # of every stiff mode (ωΔt ≥ 25) has its three roots near ρ∞^substeps = 0.107.
    n = plant.n
    V = sp.block_diag([Phi] * 3).toarray()
    W = sp.block_diag([M @ Phi] * 3).toarray()
    modal = W.T @ dense_period_map(plant) @ V
    for i in range(n):
        idx = [i, n + i, 2 * n + i]
        block = modal[np.ix_(idx, idx)]
        off = np.delete(modal[idx], idx, axis=1)
        assert np.abs(off).max() < 1e-7 * max(np.abs(block).max(), 1.0)
        if omega[i] * plant.dt >= 25.0:
            assert np.abs(np.linalg.eigvals(block)).max() < 1.5 * 0.8**10


def test_trapezoidal_limit_keeps_stiff_modes_near_unit_circle(model):
    """Contrast (method.md §8): ρ∞ = 1 (trapezoidal) leaves the stiff modes near |z| = 1."""
    M, D, K, H, Phi, omega, zeta = model
    plant = AccuratePlant(M, D, K, H, H_STEP, substeps=10, rho_inf=1.0, backend="splu")
    lam = np.linalg.eigvals(dense_period_map(plant))
    assert np.sort(np.abs(lam))[-1] > 0.99  # a stiff overdamped mode maps to ≈ (−1)^10


def test_stiff_mode_modulus_per_period():
    """A single undamped stiff mode (ω h = 2500): |z| per period ≈ ρ∞^substeps."""
    w = 2 * np.pi * 1e4
    plant = AccuratePlant(sp.csr_matrix([[1.0]]), sp.csr_matrix([[0.0]]), sp.csr_matrix([[w * w]]),
                          np.ones((1, 1)), H_STEP, substeps=10, rho_inf=0.8, backend="splu")
    lam = np.abs(np.linalg.eigvals(dense_period_map(plant)))
    assert np.all(lam < 0.5)
    assert np.all(lam < 1.5 * 0.8**10)
    # det Φ = ρ∞^(3·substeps) as ωΔt → ∞: the geometric mean of the three roots is ρ∞^substeps
    assert np.prod(lam) ** (1 / 3) == pytest.approx(0.8**10, rel=0.05)


def exact_zoh_sdof(mass, c, k, h, us):
    A = np.array([[-c / mass, -k / mass], [1.0, 0.0]])  # state (v, q)
    B = np.array([1.0 / mass, 0.0])
    Z = np.zeros((3, 3))
    Z[:2, :2], Z[:2, 2] = A * h, B * h
    E = sla.expm(Z)
    x, out = np.zeros(2), [np.zeros(2)]
    for u in us:
        x = E[:2, :2] @ x + E[:2, 2] * u
        out.append(x.copy())
    return np.array(out)


def test_second_order_convergence_under_zoh_input():
    """The error against the exact ZOH solution falls by ~4× per doubling of substeps."""
    mass, w, zeta = 0.8, 2 * np.pi * 4.0, 0.07
    k, c = mass * w * w, 2 * zeta * w * mass
    us = np.random.default_rng(1).uniform(-1.0, 1.0, 40)
    exact = exact_zoh_sdof(mass, c, k, H_STEP, us)
    errors = []
    for sub in (5, 10, 20, 40):
        plant = AccuratePlant(sp.csr_matrix([[mass]]), sp.csr_matrix([[c]]), sp.csr_matrix([[k]]),
                              np.ones((1, 1)), H_STEP, substeps=sub, rho_inf=0.8, backend="splu")
        states = plant.simulate(np.zeros(2), us[:, None, None])
        errors.append(np.abs(states[:, :, 0] - exact).max() / np.abs(exact).max())
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.4)), ratios
    assert errors[1] < 1e-2  # 10 substeps: within 1 % of the response over 6 periods of the mode


def test_period_map_is_the_step_and_linear(model, plant):
    """z⁺ = Φ z + Γ u reproduces step(); sample() is the first 2n entries; DC is K⁻¹Hᵀu."""
    M, D, K, H, Phi, *_ = model
    rng = np.random.default_rng(3)
    n, m = plant.n, plant.m
    x0 = np.vstack([Phi[:, :3], Phi[:, :3]]) @ rng.standard_normal((3, 2)) * 1e-3  # low modes
    U = rng.standard_normal((5, m, 2))
    state = plant.initial_state(x0)
    # consistent acceleration: M ã = −(D v + K q)
    assert np.allclose(M @ state.a_free, -(D @ state.v + K @ state.q), atol=1e-12 * np.abs(K @ state.q).max())
    z = state.to_vector()
    Gam = plant.period_input_matrix()
    for t in range(U.shape[0]):
        state = plant.step(state, U[t])
        z = plant.period_map(z) + Gam @ U[t]
    zs = state.to_vector()
    for block in range(3):  # rounding grows with cond(K) ≈ 1e8 here: compare block-wise
        rows = slice(block * n, (block + 1) * n)
        assert np.abs(zs[rows] - z[rows]).max() <= 1e-8 * np.abs(z[rows]).max()
    assert np.array_equal(plant.sample(state), state.to_vector()[: 2 * n])
    assert np.array_equal(plant.sampling_matrix() @ z, z[: 2 * n])
    # a held input for a long time reaches the static response K q = Hᵀ u, v = 0
    u = np.array([0.3, -0.2])
    states = plant.simulate(np.zeros(2 * n), np.tile(u, (300, 1))[:, :, None])
    q_dc = np.linalg.solve(K.toarray(), H.T @ u)
    assert np.allclose(states[-1, n:, 0], q_dc, rtol=1e-6, atol=1e-9 * np.abs(q_dc).max())
    op = plant.period_operator()
    assert np.allclose(op @ z[:, 0], plant.period_map(z[:, 0]))
    assert PlantState.from_vector(z, n).k == 2


@pytest.mark.parametrize("rayleigh", [True, False])
def test_substep_satisfies_the_generalised_alpha_equations(model, rayleigh):
    """One substep from an arbitrary (v, q, ã) under a held u: the Newmark updates and the
    α-weighted balance M a_{n+1−α_m} + D v_{n+1−α_f} + K q_{n+1−α_f} = Hᵀu hold to rounding,
    for the one-product Rayleigh substep (module notes of plant.py) and the general one."""
    M, D, K, H, *_ = model
    n = M.shape[0]
    ray = rayleigh_for(0.07, 4.0, 12.0) if rayleigh else None
    plant = AccuratePlant(M, D, K, H, H_STEP, substeps=1, backend="splu", rayleigh=ray)
    assert plant.uses_rayleigh == rayleigh
    rng = np.random.default_rng(1)
    s0 = PlantState(v=rng.standard_normal((n, 3)), q=1e-3 * rng.standard_normal((n, 3)),
                    a_free=10 * rng.standard_normal((n, 3)))
    U = rng.standard_normal((2, 3))
    s1 = plant.step(s0, U)
    Z = np.linalg.solve(M.toarray(), H.T)  # the held input's acceleration M⁻¹Hᵀ
    a0, a1 = s0.a_free + Z @ U, s1.a_free + Z @ U
    am, af, g, b, dt = plant.alpha_m, plant.alpha_f, plant.gamma, plant.beta, plant.dt
    q1 = s0.q + dt * s0.v + dt * dt * ((0.5 - b) * a0 + b * a1)
    v1 = s0.v + dt * ((1 - g) * a0 + g * a1)
    assert np.abs(s1.q - q1).max() <= 1e-14 * np.abs(q1).max()
    assert np.abs(s1.v - v1).max() <= 1e-14 * np.abs(v1).max()
    terms = [M @ ((1 - am) * a1 + am * a0), D @ ((1 - af) * s1.v + af * s0.v),
             K @ ((1 - af) * s1.q + af * s0.q), -(H.T @ U)]
    # a backward-stable solve with S_α leaves ~ε‖S_α‖‖a‖; measured 2e-13 (cond(K) = 1e8 here)
    assert np.abs(sum(terms)).max() <= 1e-11 * max(np.abs(t).max() for t in terms)


def test_rayleigh_shortcut_is_the_same_integrator(model):
    """With D = a_M M + a_K K declared, one sparse product per substep gives the same states."""
    M, D, K, H, Phi, omega, zeta = model
    a_M, a_K = rayleigh_for(0.07, 4.0, 12.0)
    fast = AccuratePlant(M, D, K, H, H_STEP, backend="splu", rayleigh=(a_M, a_K))
    plain = AccuratePlant(M, D, K, H, H_STEP, backend="splu")
    wrong = AccuratePlant(M, D, K, H, H_STEP, backend="splu", rayleigh=(a_M, 2 * a_K))
    assert fast.uses_rayleigh and not plain.uses_rayleigh and not wrong.uses_rayleigh
    U = np.random.default_rng(0).standard_normal((20, 2, 3))
    x0 = np.vstack([Phi[:, :2], Phi[:, :2]]) @ np.ones((2, 3)) * 1e-3
    a, b = fast.simulate(x0, U), plain.simulate(x0, U)
    assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()


def test_parameters():
    am, af, g, b = generalized_alpha_parameters(1.0)
    assert (am, af, g, b) == (0.5, 0.5, 0.5, 0.25)  # trapezoidal rule
    M = sp.identity(2, format="csr")
    for kwargs, name in (({"rho_inf": 1.5}, "rho_inf"), ({"substeps": 0}, "substeps"), ({"substeps": 2.5}, "substeps")):
        with pytest.raises(ParameterError) as err:
            AccuratePlant(M, 0 * M, M, np.ones((1, 2)), H_STEP, **kwargs)
        assert err.value.parameter == name and name in str(err.value)
    with pytest.raises(ParameterError, match="h"):
        AccuratePlant(M, 0 * M, M, np.ones((1, 2)), 0.0)
