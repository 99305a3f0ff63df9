"""Benchmark of every figure softtrack writes (``softtrack_cli.plots``) on a real run's data.

Reads a finished artifact folder (default ``/tmp/plotbench``; if it does not exist, it is
made first with ``python -m softtrack_cli run configs/trunk.yaml --out DIR -q``), rebuilds
the inputs the stages hand to the plot functions (reduce: Bode grid and H2 table; bound:
workspace and ‖ε‖ series; simulate: one figure per scenario; certify: the manifold (41)),
and times each plot function in one process, in the pipeline's order. The first pass is
the one a pipeline run pays (it includes matplotlib's first-draw set-up); with
``--repeats N`` the best of N further passes is printed beside it.

    /work/venv/bin/python bench/bench_plots.py [--artifacts /tmp/plotbench]
        [--save DIR] [--repeats 2]

The figures go to ``--save`` (default: a temporary folder), never into the artifact
folder, so the stage's own PNGs stay as the run wrote them.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from softtrack_cli.threads import thread_limits
import yaml

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class _Signals:
    """A stand-in for a simulation result: the stored signals plot_scenario reads."""

    t: np.ndarray
    y_t: np.ndarray
    y_ref: np.ndarray | None
    tension: np.ndarray


def _ensure_artifacts(folder: Path) -> None:
    if (folder / "certificate.h5").exists():
        return
    config = REPO / "configs" / "trunk.yaml"
    cmd = [sys.executable, "-m", "softtrack_cli", "run", str(config), "--out", str(folder), "-q"]
    print("making the artifacts:", " ".join(cmd), flush=True)
    proc = subprocess.run(cmd, cwd=REPO, check=False)
    if not (folder / "certificate.h5").exists():
        raise SystemExit(f"the run did not finish (exit {proc.returncode}); no certificate.h5 in {folder}")


def figure_jobs(folder: Path, out: Path) -> list[tuple[str, Callable[[], Path]]]:
    """``[(figure name, call)]``: each plot function bound to the inputs its stage passes."""
    from softtrack_cli import plots
    from softtrack_cli.artifacts import open_artifact

    red = open_artifact(folder / "reduced.h5", "reduce").read_all()
    bnd = open_artifact(folder / "bound.h5", "bound").read_all()
    sim = open_artifact(folder / "simulation.h5", "simulate").read_all()
    cert = open_artifact(folder / "certificate.h5", "certify").read_all()
    model = open_artifact(folder / "model.h5", "assemble")
    cable_names = list(model.read("cable_names"))
    limits = SimpleNamespace(tension_min=np.asarray(model.read("tension_min")),
                             tension_max=np.asarray(model.read("tension_max")))

    table = red["table"]
    errors = {m: np.asarray(table[m]) for m in table["methods"]}
    ws_d = bnd["workspace"]
    workspace = SimpleNamespace(marker=ws_d["marker"], static_points=ws_d["static_points"],
                                trajectory_points=ws_d["trajectory_points"], rest_position=None)
    record = yaml.safe_load(cert["record_yaml"])["iss"]
    levels = {
        "largest ‖x_r‖² sampled": float(bnd["max_reduced_state_norm"]) ** 2,
        "manifold (41), tight": record["radius_sq_tight"],
        "ℓ1 bound, from rest": record["l1_radius_sq_from_rest"],
        "manifold (41), paper's λ_min": record["radius_sq_paper"],
    }
    names = list(sim["tracked_names"])

    jobs: list[tuple[str, Callable[[], Path]]] = [
        ("reduce_bode", lambda: plots.plot_singular_values(out / "reduce_bode.png", red["frequency_response"],
                                                            int(red["order"]), str(red["design"]))),
        ("reduce_h2", lambda: plots.plot_h2_table(out / "reduce_h2.png", list(table["orders"]), errors,
                                                  float(red["full_h2_norm"]))),
        ("bound_workspace", lambda: plots.plot_workspace(out / "bound_workspace.png", workspace)),
        ("bound_eps", lambda: plots.plot_eps_series(out / "bound_eps.png", bnd["series_time"],
                                                    bnd["eps_norm_series"], float(bnd["eta"]))),
    ]
    for name, sc in sim["scenarios"].items():
        cl = sc["closed_loop"]
        res = _Signals(cl["t"], cl["y_t"], cl["y_ref"], cl["tension"])
        ol = sc.get("open_loop")
        base = None if ol is None else _Signals(ol["t"], ol["y_t"], ol["y_ref"], ol["tension"])
        jobs.append((f"simulate_{name}", lambda res=res, base=base, wanted=cl["wanted"], name=name:
                     plots.plot_scenario(out / f"simulate_{name}.png", res, base, wanted, names, cable_names, limits)))
    jobs.append(("certify_manifold", lambda: plots.plot_manifold(out / "certify_manifold.png", levels,
                                                                 float(record["workspace_level_c"]))))
    return jobs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", default="/tmp/plotbench", help="finished artifact folder (made if missing)")
    parser.add_argument("--save", default=None, help="folder for the PNGs (default: a temporary one)")
    parser.add_argument("--repeats", type=int, default=2, help="further passes; the best is printed (0: none)")
    args = parser.parse_args()
    folder = Path(args.artifacts)
    _ensure_artifacts(folder)
    if args.save:
        Path(args.save).mkdir(parents=True, exist_ok=True)
        _bench(folder, Path(args.save), args.repeats)
    else:  # the PNGs go with the temporary folder
        with tempfile.TemporaryDirectory(prefix="softtrack-plots-") as tmp:
            _bench(folder, Path(tmp), args.repeats)


def _bench(folder: Path, out: Path, repeats: int) -> None:
    """Time every figure of ``folder``'s artifacts, drawn into ``out``; print the table."""

    t0 = time.perf_counter()
    import matplotlib.figure  # noqa: F401  (the import a pipeline run pays once)
    t_import = time.perf_counter() - t0
    jobs = figure_jobs(folder, out)

    first: dict[str, float] = {}
    best: dict[str, float] = {}
    for p in range(1 + max(repeats, 0)):
        for name, call in jobs:
            t = time.perf_counter()
            call()
            dt = time.perf_counter() - t
            if p == 0:
                first[name] = dt
            else:
                best[name] = min(best.get(name, np.inf), dt)

    print(f"figures of {folder} -> {out}   (matplotlib import {t_import:.2f} s, not counted)")
    print(f"{'figure':>28} {'first s':>8} {'best s':>8}  {'pixels':>10}")
    from matplotlib.image import imread

    for name, _ in jobs:
        h, w = imread(out / f"{name}.png").shape[:2]
        b = f"{best[name]:8.3f}" if best else f"{'':8}"
        print(f"{name:>28} {first[name]:8.3f} {b}  {w:>4} x {h:<4}")
    tb = f"{sum(best.values()):8.3f}" if best else ""
    print(f"{'total':>28} {sum(first.values()):8.3f} {tb}")


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
