"""The full-order closed loop (method.md §8, §9; issue 6): plant + observer + reference model +
integrator + control law as a sparse operator, its spectral radius by ARPACK, on the
backward-Euler design model and on the accurate sampled-data plant.

Test model: a chain of 20 masses (2n = 40, 3n = 60 plant states), reduced by balanced
truncation of its continuous model to r = 6 and discretised by ZOH (as in test_controller);
the same M, D, K are the full-order plants.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.errors import InputError
from softtrack_cli.lmi.certificate import certify_iss
from softtrack_cli.lmi.closed_loop import build_closed_loop, spectral_radius
from softtrack_cli.lmi.controller import design_controller
from softtrack_cli.lmi.fullorder import (
    FullOrderLoop,
    controller_blocks,
    full_order_spectral_radius,
    loop_spectral_radius,
)
from softtrack_cli.lmi.loop import loop_design
from softtrack_cli.lmi.observer import design_observer
from softtrack_cli.lmi.reference import decoupled_reference
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction.types import ReducedModel
from softtrack_cli.model.plant import AccuratePlant

from chain_models import balanced_zoh

H = 0.04
N_MASS = 20
INPUTS, MEAS, TRACK = (9, 19), (4, 12, 19), (9, 19)


def chain_matrices(n, *, zeta=0.05):
    """M, D, K of a chain of n masses fixed at one end (total mass 0.2 kg, first mode fixed
    as n varies), Rayleigh damping ζ at the first and last mode."""
    mass, k = 0.2 / n, 50.0 * n
    K = 2 * k * np.eye(n) - k * np.eye(n, k=1) - k * np.eye(n, k=-1)
    K[-1, -1] = k
    M = mass * np.eye(n)
    w = np.sqrt(sla.eigh(K, M, eigvals_only=True))
    a_K = 2 * zeta / (w[0] + w[-1])
    a_M = a_K * w[0] * w[-1]
    return M, a_M * M + a_K * K, K, (a_M, a_K)


def selector(idx, n):
    idx = list(idx)
    return sp.csr_matrix((np.ones(len(idx)), (np.arange(len(idx)), idx)), shape=(len(idx), n))


def reduced_chain(r: int) -> ReducedModel:
    """Balanced truncation of the continuous chain, then exact ZOH at h (state x = (v, q))."""
    M, D, K, _ = chain_matrices(N_MASS)
    n = N_MASS
    Mi = np.linalg.inv(M)
    Ac = np.block([[-Mi @ D, -Mi @ K], [np.eye(n), np.zeros((n, n))]])
    Bc = np.vstack([Mi @ selector(INPUTS, n).toarray().T, np.zeros((n, len(INPUTS)))])
    Cm = np.hstack([np.zeros((len(MEAS), n)), selector(MEAS, n).toarray()])
    Ct = np.hstack([np.zeros((len(TRACK), n)), selector(TRACK, n).toarray()])
    return balanced_zoh(Ac, Bc, Cm, Ct, r, H)


@pytest.fixture(scope="module")
def design():
    model = reduced_chain(6)
    ref = decoupled_reference(model)
    return loop_design(model, design_observer(model, alpha_o=0.15),
                       design_controller(model, ref), ref)


@pytest.fixture(scope="module")
def plants():
    M, D, K, ray = chain_matrices(N_MASS)
    M, D, K = sp.csr_matrix(M), sp.csr_matrix(D), sp.csr_matrix(K)
    H_in = selector(INPUTS, N_MASS)
    Cm, Ct = selector(MEAS, N_MASS), selector(TRACK, N_MASS)
    be = DiscreteSystem(DescriptorModel(M=M, K=K, D=D, H=H_in, C_m=Cm, C_t=Ct, h=H))
    acc = AccuratePlant(M, D, K, H_in, H, rayleigh=ray)
    return be, acc, Cm, Ct


def test_spectral_radius_matches_dense_eigvals(design, plants):
    """ARPACK on the operator against numpy.linalg.eigvals of the assembled loop matrix,
    for both plants (2n = 40 and 3n = 60 plant states)."""
    be, acc, Cm, Ct = plants
    for plant in (be, acc):
        loop = FullOrderLoop(design, plant, Cm, Ct)
        chk = loop_spectral_radius(loop)
        A = loop.dense()
        dense, VR = np.linalg.eig(A)
        i = int(np.argmax(np.abs(dense)))
        rho = float(np.abs(dense[i]))
        # accuracy the residual proves (Bauer–Fike, simple eigenvalue): |Δλ| ≤ κ(λ)·‖Av − λv‖
        # for each of the two eigenpairs (ARPACK's and the dense one), to first order (factor
        # 2); κ(λ) ≈ 7e3 on the accurate plant makes ARPACK's 3e-11 residual worth up to 2e-7
        # in λ (measured 2e-9), so the former fixed rel=1e-9 was no bound of what tol gives
        v = VR[:, i] / np.linalg.norm(VR[:, i])
        kappa = float(np.linalg.norm(np.linalg.inv(VR)[i]) * np.linalg.norm(VR[:, i]))
        res_dense = float(np.linalg.norm(A @ v - dense[i] * v))
        bound = 2 * kappa * (chk.residual * rho + res_dense)
        assert abs(chk.spectral_radius - rho) <= bound and bound < 1e-6 * rho
        # the largest distinct moduli agree (the decoupled reference model repeats its poles,
        # one per tracked output; a Krylov method from one start vector sees a semisimple
        # multiple eigenvalue once)
        def distinct(v):
            out = []
            for x in np.sort(np.abs(v))[::-1]:
                if not out or out[-1] - x > 1e-7:
                    out.append(x)
            return np.array(out)
        # at a tight tol: the Ritz values below the dominant one have κ(λ) up to 1e5 (the
        # reference model's double pole), so tol = 1e-8 leaves them accurate to only ~1e-6
        fine = loop_spectral_radius(loop, tol=1e-13)
        assert np.allclose(distinct(fine.eigenvalues)[:3], distinct(dense)[:3], rtol=1e-8)
        assert chk.verified and chk.residual < 1e-8
        assert chk.plant_share + chk.controller_share == pytest.approx(1.0)
        assert chk.stable and chk.n_states == loop.shape[0] and chk.n_matvec > 0


def test_operator_is_the_loop_of_the_signals(design, plants):
    """One application of the operator equals one sample written out from the signals:
    law (15)/(20) from the controller state, observer (11) with y_m = C_m q, reference (9)
    with s* = 0, integrator (20) with y_t = C_t q, plant step with the held u."""
    be, acc, Cm, Ct = plants
    d = design
    r, m = d.r, d.m
    rng = np.random.default_rng(0)
    for plant in (be, acc):
        loop = FullOrderLoop(d, plant, Cm, Ct)
        X = rng.standard_normal(loop.shape[0])
        npl = loop.n_plant
        xp, c = X[:npl], X[npl:]
        n_o = d.n_observer
        obs, xs, x_i = c[:n_o], c[n_o:n_o + r], c[n_o + r:]
        u = -d.L_star @ xs - d.L @ obs[:r] - obs[r:r + m] - d.L_i @ x_i
        q = xp[N_MASS:2 * N_MASS]
        y_m, y_t = Cm @ q, Ct @ q
        obs1 = d.A_o @ obs + d.B_o @ u + d.K_o @ (y_m - d.C_o @ obs)
        xs1 = d.A_s @ xs
        x_i1 = x_i + y_t - d.C_s @ xs
        xp1 = be.step(xp, u) if plant is be else acc.period_map(xp, u)
        expect = np.concatenate([xp1, obs1, xs1, x_i1])
        assert np.allclose(loop.apply(X), expect, rtol=1e-12, atol=1e-12)


def test_reduced_model_as_plant_gives_the_spectrum_of_G(design):
    """With the reduced model itself as the plant, the loop (plant, observer, reference,
    integrator) is a change of coordinates of ξ of (22) with d_u = 0: same eigenvalues as G.
    Cross-checks controller_blocks against build_closed_loop (two independent
    constructions)."""
    b = controller_blocks(design)
    red = design.reduced
    Cy = np.vstack([red.C_m, red.C_t])
    A = np.block([[red.A, red.B @ b.F], [b.B_k @ Cy, b.A_k]])
    ev_loop = np.sort_complex(np.linalg.eigvals(A))
    ev_G = np.sort_complex(np.linalg.eigvals(build_closed_loop(design).G))
    assert ev_loop.shape == ev_G.shape
    assert np.allclose(np.sort(np.abs(ev_loop)), np.sort(np.abs(ev_G)), atol=1e-9)
    assert spectral_radius(A) == pytest.approx(spectral_radius(build_closed_loop(design).G),
                                               rel=1e-10)


def test_unstable_loop_fails_gevp_and_full_order(design, plants):
    be, acc, Cm, Ct = plants
    unstable = dataclasses.replace(design, L_i=-design.L_i)      # integrator of wrong sign
    assert not certify_iss(unstable, 1e-3, 1e-2, workspace_level=1.0).certified
    for plant in (be, acc):
        chk = full_order_spectral_radius(unstable, plant, Cm, Ct)
        assert not chk.stable and chk.spectral_radius > 1.01
        dense = np.max(np.abs(np.linalg.eigvals(FullOrderLoop(unstable, plant, Cm, Ct).dense())))
        assert chk.spectral_radius == pytest.approx(dense, rel=1e-9)


def test_deterministic_and_close_to_the_reduced_loop(design, plants):
    """A fixed start vector: the same numbers twice. And the full-order radius is near the
    reduced loop's ρ(G) for a good reduced model (both contain the reference model's modes)."""
    be, _, Cm, Ct = plants
    a = full_order_spectral_radius(design, be)
    b = full_order_spectral_radius(design, be)
    assert np.array_equal(a.eigenvalues, b.eigenvalues) and a.plant_share == b.plant_share
    rho_G = spectral_radius(build_closed_loop(design).G)
    assert abs(a.spectral_radius - rho_G) < 0.02


def test_inputs_are_checked(design, plants):
    be, acc, Cm, Ct = plants
    with pytest.raises(InputError, match="C_m and C_t"):
        FullOrderLoop(design, acc)
    with pytest.raises(InputError, match="must be"):
        FullOrderLoop(design, be, Cm[:2], Ct)
    with pytest.raises(InputError, match="unknown plant"):
        FullOrderLoop(design, object())
