"""Benchmark of the whole pipeline on one config (default: the trunk), as a user runs it.

Run: ``python bench/bench_pipeline.py [CONFIG] [--out DIR] [--jobs N]``

Runs ``softtrack run CONFIG --out DIR --force`` in a fresh process (Python start-up and
imports included, as in a shell or a Makefile; stages at once as ``run`` runs them by
default, one per core, or ``--jobs N``), then prints the wall time of the whole run
and each stage's own time, read back from the ``/timing`` attributes its artifact records
(``stage_s``: the stage from reading its inputs to writing its artifact, its figures not
included; the stages' solver times where they record them).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py

STAGES = [
    ("mesh", "mesh.h5"), ("assemble", "model.h5"), ("reduce", "reduced.h5"),
    ("bound", "bound.h5"), ("synth-observer", "observer.h5"),
    ("synth-controller", "controller.h5"), ("simulate", "simulation.h5"),
    ("certify", "certificate.h5"),
]


def stage_timings(out: Path) -> list[tuple[str, dict[str, float]]]:
    """``[(stage, {timing name: seconds})]`` from each artifact's ``/timing`` attributes."""
    rows = []
    for stage, name in STAGES:
        path = out / name
        if not path.exists():
            rows.append((stage, {}))
            continue
        with h5py.File(path, "r") as f:
            timing = dict(f["timing"].attrs) if "timing" in f else {}
        rows.append((stage, {k: float(v) for k, v in timing.items()}))
    return rows


def main() -> None:
    repo = Path(__file__).resolve().parents[1]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default=str(repo / "configs" / "trunk.yaml"))
    parser.add_argument("--out", default=None, help="artifact folder (default: a temporary one)")
    parser.add_argument("--jobs", type=int, default=None, help="softtrack run --jobs (default: run's own)")
    args = parser.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="softtrack-bench-"))
    cmd = [sys.executable, "-m", "softtrack_cli", "run", args.config, "--out", str(out), "--force", "-q"]
    if args.jobs is not None:
        cmd += ["--jobs", str(args.jobs)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    jobs = "run's default" if args.jobs is None else args.jobs
    print(f"softtrack run {args.config} (--jobs {jobs}): {wall:.1f} s wall, exit {proc.returncode} (artifacts in {out})")
    if proc.returncode not in (0, 1):
        print(proc.stderr[-2000:])
    total = 0.0
    print(f"{'stage':>17} {'stage s':>8}  details")
    for stage, timing in stage_timings(out):
        s = timing.pop("stage_s", float("nan"))
        total += s if s == s else 0.0
        details = ", ".join(f"{k} {v:.2f} s" for k, v in sorted(timing.items()))
        print(f"{stage:>17} {s:>8.2f}  {details}")
    print(f"{'sum of stages':>17} {total:>8.2f}  (with one job, the rest of the wall time is start-up, "
          "imports, reading and checking artifacts, and the figures, drawn after each artifact is written; "
          "with more, stages overlap)")


if __name__ == "__main__":
    main()
