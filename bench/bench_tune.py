"""Benchmark of the design search (``softtrack tune``) on the bundled robots with no design keys.

Run: ``python bench/bench_tune.py [ROBOT ...] [--workers 0 2] [--out DIR]`` (robots: trunk, beam,
finger; default all three).

For each robot the bundled config is copied with its ``observer`` and ``controller`` sections
removed (the design left free; the search checks every candidate on its default other model too,
the mesh refined twice, where the mesh can be refined: the trunk and the beam), built as far as
``bound`` once, then ``softtrack tune --force --workers W`` runs in a fresh process for each W
(0: every candidate in that process; 2: two local Dask workers). Printed per run: the wall time,
the tasks' CPU time, the candidates and how many are certified, and the chosen design's figures
against the targets (push recovery ≤ 0.40 s, step settling ≤ 0.28 s, RMS < 5 % of each
scenario's size); for a robot where nothing certifies, the reasons.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import yaml

REPO = Path(__file__).resolve().parents[1]
#: The issue's targets (the best hand design on the trunk).
PUSH_TARGET_S = 0.40
SETTLING_TARGET_S = 0.28
RMS_TARGET_PERCENT = 5.0


def free_config(robot: str, folder: Path) -> Path:
    """The bundled config without design keys, its relative paths made absolute."""
    src = REPO / "configs" / f"{robot}.yaml"
    raw = yaml.safe_load(src.read_text())
    raw.pop("observer", None)
    raw.pop("controller", None)
    imp = raw.get("mesh", {}).get("import")
    if imp and not Path(imp["path"]).is_absolute():
        imp["path"] = str((src.parent / imp["path"]).resolve())
    path = folder / f"{robot}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def softtrack(*args: str) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "softtrack_cli", *args], capture_output=True, text=True)
    return proc, time.perf_counter() - t0


def report(robot: str, workers: int, proc, wall: float, out: Path) -> None:
    path = out / "tune.h5"
    if not path.exists():
        print(f"{robot}: tune --workers {workers}: exit {proc.returncode}, no artifact\n{proc.stderr[-2000:]}")
        return
    with h5py.File(path, "r") as f:
        timing = {k: float(v) for k, v in f["timing"].attrs.items()}
        record = json.loads(f["data/record_json"][()])
    print(f"{robot}: tune --workers {workers}: {wall:.1f} s wall (search {timing.get('search_s', 0):.1f} s; CPU: "
          f"LMIs {timing.get('lmi_cpu_s', 0):.1f} s, checks {timing.get('checks_cpu_s', 0):.1f} s), exit "
          f"{proc.returncode}; {record['candidates']} candidates from {record['lmi_designs']} LMI designs "
          f"({record['lmi_failures']} failed), {record['certified']} certified, front {len(record['front'])}; "
          f"models {', '.join(record['models'])}")
    if not record["found"]:
        for reason in record["reasons"]:
            print(f"    - {reason['condition']}: {reason['nearest']}; {reason['relax']}")
        return
    ch, fig = record["chosen"], record["chosen_figures"]
    robot_fig = fig["models"]["robot"]
    print(f"    chosen: observer {ch['observer']}, controller {ch['controller']}")
    print(f"    robot: push recovered in {robot_fig['push_recovery_s']} s (target ≤ {PUSH_TARGET_S}), settling "
          f"{robot_fig['settling_s']} s (target ≤ {SETTLING_TARGET_S}), RMS {robot_fig['rms_percent']:.3g} % "
          f"(target < {RMS_TARGET_PERCENT}), max |u| {robot_fig['max_abs_u']:.3g} N, saturated "
          f"{100 * robot_fig['saturation']:.3g} % of the time")
    for name, m in fig["models"].items():
        if name != "robot":
            print(f"    {name}: push {m['push_recovery_s']} s, settling {m['settling_s']} s, RMS {m['rms_percent']:.3g} %")
    print(f"    manifold {100 * fig['manifold']:.3g} % of c; spectral radii "
          + ", ".join(f"{k} {v:.4f}" for k, v in fig["radii"].items())
          + f", backward-Euler design model {fig['design_model_radius']:.4f}")
    front = record["front"]
    fastest_robot = min((f for f in front if f["certified"]), key=lambda f: f["push"], default=None)
    if fastest_robot is not None:
        print(f"    fastest certified push on the robot in the front: {fastest_robot['push']} s "
              f"(other models {fastest_robot['push_models']} s)")
    any_fast = [f for f in front if f["push"] is not None and f["push"] <= PUSH_TARGET_S]
    if any_fast:
        best = min(any_fast, key=lambda f: f["radius"])
        print(f"    front designs with push ≤ {PUSH_TARGET_S} s on the robot: {len(any_fast)}, the most robust at "
              f"ρ max {best['radius']:.4f} ({'certified' if best['certified'] else 'NOT certified'})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robots", nargs="*", default=["trunk", "beam", "finger"])
    parser.add_argument("--workers", nargs="+", type=int, default=[0, 2])
    parser.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    args = parser.parse_args()
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="softtrack-bench-tune-"))
    work.mkdir(parents=True, exist_ok=True)
    for robot in args.robots:
        config = free_config(robot, work)
        out = work / robot
        proc, wall = softtrack("run", str(config), "--out", str(out), "--until", "bound", "-q")
        print(f"{robot}: mesh → bound: {wall:.1f} s, exit {proc.returncode}")
        if proc.returncode != 0:
            print(proc.stderr[-2000:])
            continue
        for workers in args.workers:
            proc, wall = softtrack("tune", str(config), "--out", str(out), "--force", "--workers", str(workers), "-q")
            report(robot, workers, proc, wall, out)
    print(f"(artifacts in {work})")


if __name__ == "__main__":
    main()
