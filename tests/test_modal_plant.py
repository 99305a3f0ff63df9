"""The exact zero-order-hold modal plant (model/modal_plant.py) against an independent dense
computation of the same sampled plant, the generalised-α plant's convergence to it, and the
closed loop's spectral radius on it (lmi/fullorder.py).

Test model: the beam of test_closed_loop.py (n = 96 DOFs: dense matrices are affordable).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.errors import InputError
from softtrack_cli.lmi.fullorder import controller_blocks, modal_spectral_radius
from softtrack_cli.model.modal_plant import ModalPlant
from softtrack_cli.simulate.loop_plants import FullOrderPlant
from test_closed_loop import H, build_loop  # noqa: E402


@pytest.fixture(scope="module")
def loop():
    return build_loop()


def dense_zoh(mech, h):
    """The exact sampled plant of the whole continuous model, by one dense exponential."""
    n, m = mech.n, mech.m
    M, K, D = (X.toarray() for X in (mech.M, mech.K, mech.D))
    Mi = np.linalg.inv(M)
    Ac = np.block([[np.zeros((n, n)), np.eye(n)], [-Mi @ K, -Mi @ D]])      # on (q, v)
    Bc = np.vstack([np.zeros((n, m)), Mi @ mech.H.T.toarray()])
    Z = sla.expm(np.block([[Ac, Bc], [np.zeros((m, 2 * n + m))]]) * h)
    C = np.vstack([mech.C_m.toarray(), mech.C_t.toarray()])
    return Z[:2 * n, :2 * n], Z[:2 * n, 2 * n:], np.hstack([C, np.zeros((C.shape[0], n))])


def markov(A, B, C, k):
    out, X = [], B.copy()
    for _ in range(k):
        out.append(C @ X)
        X = A @ X
    return np.array(out)


def test_the_modal_plant_is_the_exact_sampled_plant(loop):
    _, mech, _, _ = loop
    A, B, C = dense_zoh(mech, H)
    ref = markov(A, B, C, 80)
    for tol in (1e-8, 1e-12):
        mp = ModalPlant.from_mechanical(mech, H, tol=tol)
        got = markov(mp.A, mp.B, np.vstack([mp.C_m, mp.C_t]), 80)
        err = np.abs(got - ref).max() / np.abs(ref).max()
        assert err < 10 * tol + 1e-9, (tol, err)           # 1e-9: the Lanczos tolerance of the modes


def test_the_generalised_alpha_plant_converges_to_it_at_second_order(loop):
    _, mech, _, _ = loop
    mp = ModalPlant.from_mechanical(mech, H, tol=1e-12)
    ref = markov(mp.A, mp.B, np.vstack([mp.C_m, mp.C_t]), 40)
    errs = []
    for sub in (20, 40, 80):                              # in the asymptotic range
        fp = FullOrderPlant.accurate(mech, H, substeps=sub)
        st, out = fp.initial(), []
        for k in range(40):
            u = np.zeros(mech.m)
            u[0] = 1.0 if k == 0 else 0.0
            st = fp.step(st, u)
            out.append(np.concatenate(fp.outputs(st)))
        errs.append(np.abs(np.array(out) - ref[:, :, 0]).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all(ratios > 3.0) and np.all(ratios < 5.0), ratios        # 4 for a second-order method


def test_the_loop_spectral_radius_on_it_is_the_dense_loops(loop):
    _, mech, red, design = loop
    A, B, C = dense_zoh(mech, H)
    blk = controller_blocks(design)
    full = np.block([[A, B @ blk.F], [blk.B_k @ C, blk.A_k]])
    rho_dense = np.max(np.abs(np.linalg.eigvals(full)))
    sc = modal_spectral_radius(design, ModalPlant.from_mechanical(mech, H, tol=1e-12))
    assert abs(sc.spectral_radius - rho_dense) < 1e-9 and sc.verified


def test_a_model_without_rayleigh_damping_is_refused(loop):
    _, mech, _, _ = loop
    other = dataclasses.replace(mech, D=mech.D + 1e-3 * sp.identity(mech.n, format="csr"))
    with pytest.raises(InputError, match="Rayleigh damping"):
        ModalPlant.from_mechanical(other, H)
