"""The C99 export: it compiles without a warning, allocates nothing, and runs a whole scenario
in closed loop with the full-order plant as the Python runtime does, to 1e-12.

The generated source is compiled with the system's C compiler into a shared library with a
two-line harness (``sizeof`` of the state) and called through ctypes, sample by sample,
beside :class:`~softtrack_cli.runtime.Controller`; both get the same measurements (the plant
is driven by the Python runtime's tensions). Test model: the beam of test_closed_loop.py with
the model-following law and with the paper's decoupled law.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from softtrack_cli.errors import InputError
from softtrack_cli.export.bundle import build_bundle
from softtrack_cli.export.c_code import write_c
from softtrack_cli.runtime import Controller, conditional_projections
from softtrack_cli.model.loads import region_load
from softtrack_cli.simulate.closed_loop import ActuatorLimits
from softtrack_cli.simulate.loop_plants import FullOrderPlant
from softtrack_cli.simulate.scenarios import push_on_target, reference_input
from test_closed_loop import H, build_loop  # noqa: E402
from test_runtime import model_following_loop  # noqa: E402


@pytest.fixture(scope="module")
def mf_loop():
    return model_following_loop()


def c_compiler() -> str | None:
    """The system's C compiler: $CC, else cc, gcc or clang on the PATH."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


CC = c_compiler()
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler found ($CC, cc, gcc or clang): the C export "
                                "cannot be compiled here")

HARNESS = """#include <stddef.h>
#include "{p}_controller.h"
size_t harness_state_size(void) {{ return sizeof({p}_state); }}
"""


def build_library(bundle, folder: Path, prefix: str = "softtrack"):
    """Write the C export, compile it with -Wall -Wextra -pedantic -std=c99, load it."""
    table = conditional_projections(bundle.L_i) if bundle.anti_windup == "conditional" else None
    header, source = write_c(bundle, folder, "test build", prefix=prefix, conditional_table=table)
    (folder / "harness.c").write_text(HARNESS.format(p=prefix))
    lib = folder / f"lib{prefix}.so"
    run = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-pedantic", "-O2", "-fPIC", "-shared",
                          str(source), str(folder / "harness.c"), "-o", str(lib), "-lm"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "warning" not in run.stderr, run.stderr
    so = ctypes.CDLL(str(lib))
    dp = ctypes.POINTER(ctypes.c_double)
    getattr(so, f"{prefix}_init").argtypes = [ctypes.c_void_p, ctypes.c_int]
    for name in (f"{prefix}_step", f"{prefix}_step_with_s_star"):
        getattr(so, name).argtypes = [ctypes.c_void_p, dp, dp, dp, dp]
        getattr(so, name).restype = ctypes.c_int
    so.harness_state_size.restype = ctypes.c_size_t
    return so, header, source


class CController:
    """The compiled controller, called like the Python runtime."""

    def __init__(self, so, bundle, hold: bool = False, prefix: str = "softtrack") -> None:
        self.so, self.b, self.p = so, bundle, prefix
        self.state = ctypes.create_string_buffer(so.harness_state_size())
        getattr(so, f"{prefix}_init")(self.state, int(hold))

    @staticmethod
    def _ptr(a):
        return None if a is None else np.ascontiguousarray(a, float).ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def _call(self, fn, measured, reference, tracked):
        out = np.zeros(self.b.m)
        keep = [np.ascontiguousarray(measured, float), np.ascontiguousarray(reference, float),
                None if tracked is None else np.ascontiguousarray(tracked, float)]
        code = getattr(self.so, f"{self.p}_{fn}")(self.state, self._ptr(keep[0]), self._ptr(keep[2]),
                                                  self._ptr(keep[1]), self._ptr(out))
        return code, out

    def step(self, measured, wanted, tracked=None):
        return self._call("step", measured, wanted, tracked)

    def step_with_s_star(self, measured, s_star, tracked=None):
        return self._call("step_with_s_star", measured, s_star, tracked)

    def _doubles(self) -> np.ndarray:
        """The struct's leading double fields, in order: xi, x_star, x_i, measured_offset,
        command, applied, tension (a view on the C state)."""
        b = self.b
        count = b.n_observer + b.r + b.p_t + b.p_m + 3 * b.m
        return np.frombuffer(self.state, dtype=np.float64, count=count)

    def observer_state(self) -> np.ndarray:
        return self._doubles()[:self.b.n_observer].copy()

    def sync_from(self, py: Controller) -> None:
        """Put the Python runtime's state into the C state."""
        b, d = self.b, self._doubles()
        n, r, pt, pm, m = b.n_observer, b.r, b.p_t, b.p_m, b.m
        d[:n], d[n:n + r], d[n + r:n + r + pt] = py.observer_state, py.reference_state, py.integrator
        o = n + r + pt + pm
        if py.last is not None:
            d[o + m:o + 2 * m], d[o + 2 * m:o + 3 * m] = py.last.applied, py.last.tension


def make_bundle(design, mech, anti_windup="back-calculation", shaping_enabled=False):
    bundle, _ = build_bundle(design, mech, ActuatorLimits.from_mechanical(mech), feedforward=None,
                             anti_windup=anti_windup, back_calculation_gain=1.0, shaping_enabled=shaping_enabled,
                             certified=True, verdict="robot", provenance={"synth-controller": "0" * 64},
                             softtrack_version="test")
    return bundle


def run_both(bundle, so, mech, wanted, s_star=None, push=None, nan_at=None, prefix="softtrack"):
    """One scenario in closed loop with the accurate plant and the Python runtime; at every
    sample the C controller starts from the runtime's state and steps on the same
    measurement. (Comparing two separate closed loops instead would also measure the loop's
    amplification of rounding: the controller alone need not be stable, and while a cable
    saturates its channel is open.) ``push``: (load matrix, Push). Returns the two tension
    series and the two observer states after each sample."""
    load, push = push if push else (None, None)
    plant = FullOrderPlant.accurate(mech, H, load=load)
    state = plant.initial()
    py = Controller(bundle, on_invalid="hold")
    cc = CController(so, bundle, hold=True, prefix=prefix)
    T = wanted.shape[0] - 1 if s_star is None else s_star.shape[0]
    forces = push.series(T, H) if push else np.zeros((T, 3))
    padded = np.vstack([wanted, np.repeat(wanted[-1:], bundle.preview + 1, axis=0)])
    py_t, c_t, xi = [], [], []
    for k in range(T):
        y = plant.outputs(state)[0] + bundle.measured.offset  # the sensors read from the undeformed rest
        if nan_at == k:
            y[1] = np.nan
        cc.sync_from(py)
        if s_star is None:
            lam = py.step(y, padded[k + bundle.preview])
            code, lam_c = cc.step(y, padded[k + bundle.preview])
        else:
            lam = py.step_with_s_star(y, s_star[k])
            code, lam_c = cc.step_with_s_star(y, s_star[k])
        assert code == (1 if nan_at == k else 0), k
        py_t.append(lam)
        c_t.append(lam_c)
        xi.append((py.observer_state.copy(), cc.observer_state().copy()))
        state = plant.step(state, lam - bundle.pretension, forces[k] if plant.n_force else None)
    return np.array(py_t), np.array(c_t), xi


@pytest.fixture(scope="module")
def mf(mf_loop):
    return mf_loop


def test_c_runs_a_model_following_scenario_with_a_push_as_python_does(mf, tmp_path):
    """Online shaping (S1), back-calculation, a push that saturates a cable, one NaN sample
    held: the C tensions match the runtime's to 1e-12 (relative to the tension range)."""
    mech, _red, design = mf
    bundle = make_bundle(design, mech)
    assert bundle.shaping == "exact-inverse"
    so, header, source = build_library(bundle, tmp_path)
    from test_closed_loop import beam

    mesh, _ = beam()
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, 0.008)
    sc = push_on_target(mech.tracked_names, [0, 1e-3, 0], [0, 0.08, 0], H, settle=1.0, duration=0.6, after=6.0,
                        move_time=0.4)
    py, c, xi = run_both(bundle, so, mech, sc.wanted, push=(load, sc.push), nan_at=30)
    scale = float(np.max(bundle.tension_max))
    assert np.max(np.abs(py - c)) <= 1e-12 * scale, np.max(np.abs(py - c))
    worst = max(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-300) for a, b in xi)
    assert worst <= 1e-12
    # the scenario exercised the limits (so the clip and the anti-windup ran in C too)
    assert np.any(np.isclose(py, bundle.tension_max[None, :], rtol=0, atol=1e-15)
                  | np.isclose(py, bundle.tension_min[None, :], rtol=0, atol=1e-15))
    # no allocation: the source has no malloc/calloc/realloc/free and no variable-length array
    text = source.read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text)
    assert "static const double A_o[" in text and "certif" in header.read_text()


def test_c_runs_the_decoupled_law_with_conditional_anti_windup_and_given_s_star(tmp_path):
    """The paper's law (s* = the wanted outputs), conditional integration (the C table of
    pseudo-inverses), s* given sample by sample."""
    mesh, mech, _red, design = build_loop()
    bundle = make_bundle(design, mech, anti_windup="conditional")
    assert bundle.shaping == "wanted-as-reference" and bundle.preview == 0
    so, _, _ = build_library(bundle, tmp_path, prefix="beam")
    limits = ActuatorLimits.from_mechanical(mech)
    sc = push_on_target(mech.tracked_names, [0, 2e-3, 0], [0, 0.06, 0], H, settle=1.0, duration=0.6, after=1.0)
    s_star = reference_input(design, sc.wanted, limits)
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, 0.008)
    py, c, _ = run_both(bundle, so, mech, sc.wanted, s_star=s_star, push=(load, sc.push), prefix="beam")
    assert np.any(py <= bundle.tension_min + 1e-12) or np.any(py >= bundle.tension_max - 1e-12)
    assert np.max(np.abs(py - c)) <= 1e-12 * float(np.max(bundle.tension_max))
    # the wanted-as-reference step is the same loop
    py2, cc2 = Controller(bundle), CController(so, bundle, prefix="beam")
    y = bundle.measured.offset + 1e-4
    for k in range(5):
        a = py2.step(y, sc.wanted[k])
        _, b = cc2.step(y, sc.wanted[k])
        assert np.max(np.abs(a - b)) <= 1e-14


def test_c_return_codes_without_hold(mf, tmp_path):
    mech, _red, design = mf
    bundle = make_bundle(design, mech)
    so, _, _ = build_library(bundle, tmp_path)
    cc = CController(so, bundle, hold=False)
    y = np.array(bundle.measured.offset)
    bad = y.copy()
    bad[0] = np.inf
    assert cc.step(bad, np.zeros(bundle.p_t))[0] == -1      # INVALID, nothing moved
    assert cc.step(y, np.array([np.nan, 0.0]))[0] == -1
    code, lam = cc.step(y, np.zeros(bundle.p_t))
    assert code == 0
    np.testing.assert_allclose(lam, bundle.pretension, rtol=0, atol=1e-15)


def test_c_export_refuses_conditional_without_its_table(mf, tmp_path):
    mech, _red, design = mf
    bundle = make_bundle(design, mech, anti_windup="conditional")
    with pytest.raises(InputError, match="table of pseudo-inverses"):
        write_c(bundle, tmp_path, "x")
