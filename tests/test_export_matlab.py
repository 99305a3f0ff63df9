"""The MATLAB export: the toolbox's four .mat files under its names and shapes, the whole
bundle in softtrack_controller.mat, loaded back with scipy and compared exactly; the files
are deterministic and say in their header whether the design is certified.

Test model: the beam of test_closed_loop.py with the model-following law.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.io import loadmat

from softtrack_cli.export.bundle import build_bundle
from softtrack_cli.export.matlab import MAT_HEADER_TEXT, MATLAB_FILES, write_matlab
from softtrack_cli.simulate.closed_loop import ActuatorLimits
from test_runtime import model_following_loop  # noqa: E402


@pytest.fixture(scope="module")
def mf_loop():
    return model_following_loop()


def write(bundle, red, mech, folder):
    n = mech.n
    C_full = sp.hstack([sp.csr_matrix((mech.C_m.shape[0], n)), mech.C_m], format="csc")
    return write_matlab(bundle, folder, "certified for the robot (test)", A_r=red.A, B_r=red.B, C_r=red.C_m,
                        C_rt=red.C_t, W=red.W, C_full=C_full)


@pytest.fixture(scope="module")
def exported(mf_loop, tmp_path_factory):
    mech, red, design = mf_loop
    bundle, _ = build_bundle(design, mech, ActuatorLimits.from_mechanical(mech), feedforward=None,
                             anti_windup="back-calculation", back_calculation_gain=1.0, shaping_enabled=False,
                             certified=True, verdict="robot", provenance={}, softtrack_version="0.1.0")
    folder = tmp_path_factory.mktemp("matlab")
    return bundle, red, mech, folder, write(bundle, red, mech, folder)


def test_the_toolbox_files_have_its_names_and_shapes(exported):
    """What the toolbox's getMatlabMatrices.py reads: defaultMatrices (T, Ar, Br, Cr, C),
    feedback (L, Li, L_star), trackingMatrices (A_star, B_star, C_star), obsMatrices (Ae, Be,
    Ce, obs)."""
    bundle, red, mech, folder, _ = exported
    r, m, p_m, n_o = bundle.r, bundle.m, bundle.p_m, bundle.n_observer
    d = loadmat(folder / "defaultMatrices.mat")
    assert d["Ar"].shape == (r, r) and d["Br"].shape == (r, m) and d["Cr"].shape == (p_m, r)
    assert d["T"].shape == (2 * mech.n, r) and d["C"].shape == (p_m, 2 * mech.n)
    np.testing.assert_array_equal(d["Ar"], red.A)
    np.testing.assert_array_equal(d["T"], red.W)
    # the toolbox's x = [v; d]: C x are the measured outputs, T' x the reduced state
    rng = np.random.default_rng(1)
    x = rng.standard_normal(2 * mech.n)
    np.testing.assert_allclose(sp.csr_matrix(d["C"]) @ x, mech.C_m @ x[mech.n:], rtol=1e-14, atol=0)
    f = loadmat(folder / "feedback.mat")
    for key, value in (("L", bundle.L), ("Li", bundle.L_i), ("L_star", bundle.L_star)):
        np.testing.assert_array_equal(np.asarray(f[key]), value)  # the toolbox wraps it in np.matrix
    t = loadmat(folder / "trackingMatrices.mat")
    for key, value in (("A_star", bundle.A_s), ("B_star", bundle.B_s), ("C_star", bundle.C_s)):
        np.testing.assert_array_equal(t[key], value)
    o = loadmat(folder / "obsMatrices.mat")
    assert o["obs"].shape == (n_o, p_m) and o["Ae"].shape == (n_o, n_o)
    for key, value in (("Ae", bundle.A_o), ("Be", bundle.B_o), ("Ce", bundle.C_o), ("obs", bundle.K_o)):
        np.testing.assert_array_equal(o[key], value)


def test_the_whole_bundle_round_trips(exported):
    bundle, _, _, folder, _ = exported
    c = loadmat(folder / "softtrack_controller.mat")
    for key in ("A_o", "B_o", "C_o", "K_o", "L", "L_star", "L_i", "A_s", "B_s", "C_s", "M_inv", "CA_kappa",
                "K_aw", "tracked_from_measured"):
        np.testing.assert_array_equal(c[key], getattr(bundle, key), err_msg=key)
    np.testing.assert_array_equal(c["N_ff"], bundle.N_ff)
    np.testing.assert_array_equal(c["pretension"].ravel(), bundle.pretension)
    np.testing.assert_array_equal(c["measured_offset"].ravel(), bundle.measured.offset)
    assert c["h"].item() == bundle.h and c["preview"].item() == bundle.preview
    assert str(c["shaping"][0]) == "exact-inverse" and str(c["anti_windup"][0]) == "back-calculation"
    assert [str(v[0][0]) for v in c["measured_names"]] == list(bundle.measured.names)
    assert [str(v[0][0]) for v in c["cable_names"]] == list(bundle.cables.names)
    # the step function uses the bundle's names
    step = (folder / "softtrack_step.m").read_text()
    for name in ("ctrl.M_inv", "ctrl.CA_kappa", "ctrl.K_o", "ctrl.L_star", "ctrl.K_aw", "ctrl.tracked_from_measured"):
        assert name in step
    assert step.startswith("function [tension, state, status] = softtrack_step(")


def test_the_files_are_deterministic_and_say_whether_certified(exported, tmp_path):
    bundle, red, mech, folder, paths = exported
    assert [p.name for p in paths] == list(MATLAB_FILES)
    again = write(bundle, red, mech, tmp_path)
    for a, b in zip(paths, again):
        assert a.read_bytes() == b.read_bytes(), a.name
    head = (folder / "feedback.mat").read_bytes()[:MAT_HEADER_TEXT].decode("ascii")
    assert head.startswith("MATLAB 5.0 MAT-file, softtrack 0.1.0 controller: certified for the robot")
    uncertified = dataclasses.replace(bundle, certified=False, verdict="none")
    for path in write(uncertified, red, mech, tmp_path / "u"):
        if path.suffix == ".mat":
            assert b"NOT CERTIFIED" in path.read_bytes()[:MAT_HEADER_TEXT], path.name
            assert loadmat(path)["softtrack_certified"].item() == 0
