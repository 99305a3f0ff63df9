"""Benchmark of one controller sample: the numpy runtime and the C export (issue 17).

Reads the controller bundle of a design (``softtrack run configs/trunk.yaml --out DIR``
writes ``DIR/controller_bundle.json``), then times ``steps`` consecutive samples of

1. :meth:`softtrack_cli.runtime.Controller.step` (numpy; target < 200 µs per sample), each
   timed with ``perf_counter_ns``;
2. the C export's ``<prefix>_step`` (target < 20 µs), compiled with the system's C compiler
   at ``-O2`` into a small program that times each call with ``clock_gettime(CLOCK_MONOTONIC)``.

Each runs in closed loop with the bundle's own design model (plus 1 µm of measurement noise,
the same in both), tracking the first scenario of ``controller_references.json`` that the
certificate covers (forth and back, repeated). The script prints min, median
and 99th percentile of each, and the largest difference between the two tension series.

    python bench/bench_runtime.py [--out build/trunk] [--steps 20000] [--cc cc]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from softtrack_cli.export.c_code import write_c
from softtrack_cli.runtime import Controller, conditional_projections, read_bundle
from softtrack_cli.threads import thread_limits

MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "softtrack_controller.h"

#define R SOFTTRACK_R
#define M SOFTTRACK_M
#define PM SOFTTRACK_P_M
#define PT SOFTTRACK_P_T

/* the design model as the plant: x+ = A x + B u, y = C x + offset + noise */
static double A[R * R], B[R * M], C[PM * R], OFF[PM];

int main(int argc, char **argv)
{
    long n = atol(argv[1]), k;
    FILE *model = fopen(argv[2], "rb"), *in = fopen(argv[3], "rb"), *out = fopen(argv[4], "wb");
    static double x[R], xn[R], y[PM], noise[PM], w[PT], lam[M];
    softtrack_state s;
    struct timespec t0, t1;
    int i, j;
    if (!model || !in || !out) return 2;
    if (fread(A, sizeof(double), R * R, model) != R * R || fread(B, sizeof(double), R * M, model) != R * M
        || fread(C, sizeof(double), PM * R, model) != PM * R || fread(OFF, sizeof(double), PM, model) != PM) return 3;
    softtrack_init(&s, 0);
    for (k = 0; k < n; ++k) {
        long long ns;
        if (fread(noise, sizeof(double), PM, in) != PM || fread(w, sizeof(double), PT, in) != PT) return 3;
        for (i = 0; i < PM; ++i) {
            double acc = 0.0;
            for (j = 0; j < R; ++j) acc += C[i * R + j] * x[j];
            y[i] = acc + OFF[i] + noise[i];
        }
        clock_gettime(CLOCK_MONOTONIC, &t0);
        if (softtrack_step(&s, y, NULL, w, lam) != SOFTTRACK_OK) return 4;
        clock_gettime(CLOCK_MONOTONIC, &t1);
        ns = (long long)(t1.tv_sec - t0.tv_sec) * 1000000000LL + (t1.tv_nsec - t0.tv_nsec);
        for (i = 0; i < R; ++i) {
            double acc = 0.0;
            for (j = 0; j < R; ++j) acc += A[i * R + j] * x[j];
            for (j = 0; j < M; ++j) acc += B[i * M + j] * s.applied[j];
            xn[i] = acc;
        }
        for (i = 0; i < R; ++i) x[i] = xn[i];
        fwrite(lam, sizeof(double), M, out);
        fwrite(&ns, sizeof(long long), 1, out);
    }
    fclose(model);
    fclose(in);
    fclose(out);
    return 0;
}
"""


def wanted_series(bundle, folder: Path, steps: int) -> np.ndarray:
    """The wanted samples κ ahead (steps, p_t): the first scenario of the references file that
    the certificate covers (within the tension limits),
    forward then backward, again and again (continuous: no step for the exact inverse to
    follow in one sample); zeros without one."""
    wanted = np.zeros((steps, bundle.p_t))
    refs = folder / "controller_references.json"
    if refs.is_file():
        scenarios = json.loads(refs.read_text())["scenarios"]
        first = next((sc for sc in scenarios.values() if sc["covered_by_certificate"]), None)
        if first is not None:
            w = np.asarray(first["wanted"], float)
            idx = (np.arange(steps) + bundle.preview) % (2 * w.shape[0])
            wanted = w[np.where(idx < w.shape[0], idx, 2 * w.shape[0] - 1 - idx)]
    return wanted


def stats(ns: np.ndarray) -> str:
    us = np.asarray(ns, float) / 1e3
    return f"min {us.min():.2f} µs, median {np.median(us):.2f} µs, p99 {np.percentile(us, 99):.2f} µs"


def design_model(bundle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A_r``, ``B_r``, ``C_m``: the first blocks of the observer's ``A_o``, ``B_o``, ``C_o``."""
    r = bundle.r
    return bundle.A_o[:r, :r], bundle.B_o[:r], bundle.C_o[:, :r]


def bench_python(bundle, wanted: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The runtime in closed loop with the bundle's own design model, measurement noise added;
    only ``step`` is timed. Returns the tensions and the time of each step (ns)."""
    A, B, C = design_model(bundle)
    ctrl = Controller(bundle)
    x = np.zeros(bundle.r)
    out = np.empty((wanted.shape[0], bundle.m))
    ns = np.empty(wanted.shape[0], dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(wanted.shape[0]):
        y = C @ x + bundle.measured.offset + noise[k]
        t0 = clock()
        out[k] = ctrl.step(y, wanted[k])
        ns[k] = clock() - t0
        x = A @ x + B @ ctrl.last.applied
    return out, ns


def bench_c(bundle, wanted: np.ndarray, noise: np.ndarray, cc: str) -> tuple[np.ndarray, np.ndarray]:
    """The C step in its own closed loop with the same design model, noise and trajectory
    (the controller alone need not be stable, so the two are compared loop against loop,
    never by replaying one loop's measurements into the other)."""
    with tempfile.TemporaryDirectory(prefix="bench_runtime_") as tmp:
        tmp = Path(tmp)
        table = conditional_projections(bundle.L_i) if bundle.anti_windup == "conditional" else None
        _, source = write_c(bundle, tmp, "benchmark build", conditional_table=table)
        (tmp / "main.c").write_text(MAIN)
        exe = tmp / "bench"
        build = subprocess.run([cc, "-std=c99", "-O2", str(source), str(tmp / "main.c"), "-o", str(exe), "-lm"],
                               capture_output=True, text=True)
        if build.returncode != 0:
            raise SystemExit(f"the C build failed:\n{build.stderr}")
        A, B, C = design_model(bundle)
        np.concatenate([A.ravel(), B.ravel(), C.ravel(), bundle.measured.offset]).tofile(tmp / "model.bin")
        np.hstack([noise, wanted]).astype(np.float64).tofile(tmp / "in.bin")
        subprocess.run([str(exe), str(wanted.shape[0]), str(tmp / "model.bin"), str(tmp / "in.bin"),
                        str(tmp / "out.bin")], check=True)
        rec = np.dtype([("lam", np.float64, bundle.m), ("ns", np.int64)])
        out = np.fromfile(tmp / "out.bin", dtype=rec)
        return out["lam"].copy(), out["ns"].copy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/trunk"), help="folder with controller_bundle.json")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--cc", default=os.environ.get("CC", "cc"))
    args = parser.parse_args()
    bundle = read_bundle(args.out / "controller_bundle.json")
    if bundle.shaping != "exact-inverse":
        raise SystemExit(f"this benchmark times step() with the on-line shaping; the design's s* is {bundle.shaping}")
    print(f"bundle {args.out / 'controller_bundle.json'}: r = {bundle.r}, {bundle.n_observer} observer states, "
          f"m = {bundle.m}, p_m = {bundle.p_m}, p_t = {bundle.p_t}, κ = {bundle.preview}, "
          f"anti-windup {bundle.anti_windup}, {'certified' if bundle.certified else 'NOT certified'}")
    wanted = wanted_series(bundle, args.out, args.steps)
    noise = 1e-6 * np.random.default_rng(0).standard_normal((args.steps, bundle.p_m))
    with thread_limits():
        lam_py, ns_py = bench_python(bundle, wanted, noise)
    warm = min(100, args.steps // 10)
    print(f"numpy Controller.step ({args.steps} samples, first {warm} dropped): {stats(ns_py[warm:])} "
          f"(target < 200 µs)", flush=True)
    cc = shutil.which(args.cc)
    if cc is None:
        print(f"C step: no compiler {args.cc!r} on the PATH, skipped")
        return
    lam_c, ns_c = bench_c(bundle, wanted, noise, cc)
    print(f"C softtrack_step (-O2, {args.steps} samples, first {warm} dropped): {stats(ns_c[warm:])} "
          f"(target < 20 µs)")
    print(f"largest |λ_C − λ_numpy| between the two closed loops: {np.max(np.abs(lam_c - lam_py)):.2e} N "
          f"(saturated samples: {int(np.sum(np.any((lam_py <= bundle.tension_min + 1e-12) | (lam_py >= bundle.tension_max - 1e-12), axis=1)))})")


if __name__ == "__main__":
    main()
