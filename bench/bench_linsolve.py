"""Benchmark of the sparse factorisation backends (``softtrack_cli/linsolve.py``).

Run: ``python bench/bench_linsolve.py [--refinement 1.0 2.0] [--repeats 3]``

Builds the trunk of ``configs/trunk.yaml`` at each ``mesh.trunk.refinement`` (stages mesh and
assemble, in a temporary folder; 1.0 is the default trunk, 4551 DOFs, 2.0 about 31k DOFs) and
forms the two SPD matrices the pipeline factorises and solves with most:

- ``S = M + hD + h²K``, the backward-Euler matrix of the descriptor model (method.md §2);
- ``S_α = c_M M + c_K K``, one generalised-α substep of the accurate plant at bound's
  substeps (method.md §8), whose solves are most of the time of stages bound and simulate.

For every backend it prints the factorisation time, the time of one solve with 1, 4 and 7
right-hand sides (Fortran-ordered, as the accurate plant passes its column slices; the
plant solves with 4 columns in bound and m + n_force in simulate), the largest difference
of the solution from SuperLU's relative to its largest entry, and the relative residual
``‖S x − b‖ / ‖b‖``. For the backends of ``factorize`` it then times one control period of
the accurate plant (``bound.substeps`` substeps, the plant's default threads) with 4 and 7
columns, and whether the solve releases the GIL: two threads solving two halves of 4
columns at once against one thread solving both halves in turn (≈ 2: released; ≈ 1: held).

Backends: those ``factorize`` has on this machine (``cholmod`` with the ``fast`` extra,
``cvxopt``, ``splu``), and ``cholespy`` through its own API when it is importable, as a
candidate. Times are minima (factorisation over ``--repeats``, solves over 20); the
machine is shared, so read them as upper bounds.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import yaml

from softtrack_cli.threads import thread_limits

REPO = Path(__file__).resolve().parents[1]

#: Right-hand-side counts timed per solve.
RHS_COUNTS = (1, 4, 7)

#: Solves per timing (the minimum is printed).
SOLVE_REPEATS = 20

#: Periods per plant timing (the minimum is printed).
PERIOD_REPEATS = 5


def build_trunk(refinement: float, folder: Path):
    """The trunk's MechanicalModel, h and bound's substeps at that mesh refinement."""
    from softtrack_cli.artifacts import artifact_path, open_artifact
    from softtrack_cli.codecs.model import sampled_from_artifact

    config = yaml.safe_load((REPO / "configs" / "trunk.yaml").read_text())
    config["mesh"]["trunk"]["refinement"] = refinement
    path = folder / f"trunk_{refinement:g}.yaml"
    path.write_text(yaml.safe_dump(config))
    out = folder / f"trunk_{refinement:g}"
    for stage in ("mesh", "assemble"):
        subprocess.run([sys.executable, "-m", "softtrack_cli", stage, str(path), "--out", str(out), "-q"],
                       check=True)
    sampled = sampled_from_artifact(open_artifact(artifact_path(out, "assemble"), "assemble"))
    mech, h = sampled.mech, sampled.h
    substeps = int(config.get("bound", {}).get("substeps", 20))
    return mech, h, substeps


def substep_matrix(mech, h: float, substeps: int) -> sp.csc_matrix:
    """``S_α`` of the accurate plant as it forms it (Rayleigh damping)."""
    from softtrack_cli.model.plant import DEFAULT_RHO_INF, AccuratePlant

    plant = AccuratePlant(mech.M, mech.D, mech.K, mech.H, h, substeps=substeps, rho_inf=DEFAULT_RHO_INF,
                          backend="splu", rayleigh=(mech.rayleigh_mass, mech.rayleigh_stiffness), threads=1)
    am, af, g, b, dt = plant.alpha_m, plant.alpha_f, plant.gamma, plant.beta, plant.dt
    a_M, a_K = mech.rayleigh_mass, mech.rayleigh_stiffness
    c_M = (1.0 - am) + (1.0 - af) * g * dt * a_M
    c_K = (1.0 - af) * b * dt * dt + (1.0 - af) * g * dt * a_K
    return sp.csc_matrix(c_M * mech.M + c_K * mech.K)


def cholespy_factor(A: sp.csc_matrix):
    """cholespy through its own API: the lower triangle, CSC, int32 indices, C-ordered solves."""
    import cholespy

    L = sp.tril(A, format="csc")
    L.sum_duplicates()
    f = cholespy.CholeskySolverD(A.shape[0], L.indptr.astype(np.int32), L.indices.astype(np.int32),
                                 L.data.astype(np.float64), cholespy.MatrixType.CSC)

    def solve(b: np.ndarray) -> np.ndarray:
        rhs = np.ascontiguousarray(b, dtype=np.float64)
        x = np.empty_like(rhs)
        f.solve(rhs, x)
        return x

    return solve


def candidates() -> dict[str, object]:
    """``{name: factor(A) -> solve}`` for every backend available here."""
    from softtrack_cli.linsolve import factorize, installed_backends

    out: dict[str, object] = {}
    for name in installed_backends():
        out[name] = lambda A, name=name: factorize(A, spd=True, backend=name).solve
    try:
        import cholespy  # noqa: F401

        out["cholespy (candidate)"] = cholespy_factor
    except ImportError:
        pass
    return out


def best(fn, repeats: int) -> tuple[float, object]:
    """(minimum seconds, last result) of ``repeats`` calls."""
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def gil_ratio(solve, B: np.ndarray) -> float:
    """(one thread solving both halves in turn) / (two threads, one half each)."""
    halves = [np.asfortranarray(B[:, :2]), np.asfortranarray(B[:, 2:4])]

    def work(b):
        for _ in range(SOLVE_REPEATS):
            solve(b)

    t_seq, _ = best(lambda: [work(b) for b in halves], 2)
    with ThreadPoolExecutor(2) as pool:
        t_par, _ = best(lambda: list(pool.map(work, halves)), 2)
    return t_seq / t_par


def plant_period(mech, h: float, substeps: int, backend: str, k: int) -> float:
    """Seconds of one control period of the accurate plant with ``k`` columns."""
    from softtrack_cli.model.plant import AccuratePlant

    with AccuratePlant(mech.M, mech.D, mech.K, mech.H, h, substeps=substeps, backend=backend,
                       rayleigh=(mech.rayleigh_mass, mech.rayleigh_stiffness)) as plant:
        U = 0.1 * np.random.default_rng(1).standard_normal((mech.m, k))
        state = plant.step(plant.zero_state(k), U)  # warm-up (and the thread pool)
        t, _ = best(lambda: plant.step(state, U), PERIOD_REPEATS)
    return t


def run_matrix(label: str, A: sp.csc_matrix, repeats: int, plant_args=None) -> None:
    from softtrack_cli.linsolve import factorize

    n = A.shape[0]
    L = sp.tril(A)
    print(f"\n{label}: n = {n}, nnz = {A.nnz} (lower triangle {L.nnz})")
    rng = np.random.default_rng(0)
    B = np.asfortranarray(rng.standard_normal((n, max(RHS_COUNTS))))
    ref = factorize(A, spd=True, backend="splu").solve(B)
    head = "".join(f"  solve k={k:<2d}" for k in RHS_COUNTS)
    print(f"{'backend':>22} {'factor ms':>10}{head}  {'max|Δx|/max|x|':>15} {'residual':>9}"
          f"  {'period k=1':>10} {'period k=4':>10} {'period k=7':>10}  {'GIL ratio':>9}")
    for name, make in candidates().items():
        t_factor, solve = best(lambda: make(A), repeats)
        cells = []
        for k in RHS_COUNTS:
            b = B[:, 0].copy() if k == 1 else np.asfortranarray(B[:, :k])
            t_solve, _ = best(lambda: solve(b), SOLVE_REPEATS)
            cells.append(f"  {t_solve * 1e3:10.2f}")
        X = solve(B)
        diff = np.abs(X - ref).max() / np.abs(ref).max()
        resid = np.linalg.norm(A @ X - B) / np.linalg.norm(B)
        periods = ["", "", ""]
        if plant_args is not None and not name.endswith("(candidate)"):
            periods = [f"{plant_period(*plant_args, name, k) * 1e3:8.1f}ms" for k in (1, 4, 7)]
        print(f"{name:>22} {t_factor * 1e3:10.1f}{''.join(cells)}  {diff:15.1e} {resid:9.1e}"
              f"  {periods[0]:>10} {periods[1]:>10} {periods[2]:>10}  {gil_ratio(solve, B):9.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refinement", type=float, nargs="+", default=[1.0, 2.0],
                    help="mesh.trunk.refinement values (1.0: the default trunk)")
    ap.add_argument("--repeats", type=int, default=3, help="factorisations per backend")
    args = ap.parse_args()
    from softtrack_cli.linsolve import BACKEND_VARIABLE, installed_backends, resolve_backend

    print(f"backends installed: {', '.join(installed_backends())}; 'auto' uses "
          f"{resolve_backend('auto')} for SPD matrices ({BACKEND_VARIABLE} chooses)")
    with tempfile.TemporaryDirectory(prefix="softtrack-bench-linsolve-") as tmp:
        for refinement in args.refinement:
            t0 = time.perf_counter()
            mech, h, substeps = build_trunk(refinement, Path(tmp))
            print(f"\ntrunk, refinement {refinement:g}: {mech.n} DOFs, built in "
                  f"{time.perf_counter() - t0:.1f} s")
            S = sp.csc_matrix(mech.M + h * mech.D + (h * h) * mech.K)
            run_matrix("S = M + hD + h²K", S, args.repeats)
            run_matrix(f"S_α (generalised-α, {substeps} substeps)", substep_matrix(mech, h, substeps),
                       args.repeats, plant_args=(mech, h, substeps))


if __name__ == "__main__":
    with thread_limits():
        main()
