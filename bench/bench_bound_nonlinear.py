"""Benchmark of stage ``bound`` on the nonlinear robot (``bound.plant: nonlinear``, method.md §4, §10).

Runs, through the command line, on a config (default ``configs/trunk.yaml``):

1. ``bound`` on the accurate linear plant with the config's sweep (the default: 16 corners,
   32 random holds, 16 chirps of 10 s): wall time, η, c, the ε-against-reach table;
2. ``bound`` on the linear and on the nonlinear plant with the same *subset* of that sweep
   (``--corners``, ``--random``, ``--chirps`` trajectories of ``--duration`` s; the whole
   sweep with ``--full``), the nonlinear one on ``--workers`` worker processes: wall time,
   peak memory of the process tree (the stage and its workers, sampled from /proc every
   0.1 s), η, c, the ε-against-reach tables, the Newton work;
3. from the CPU seconds of each batch (the artifact's ``/timing``), the CPU time per
   trajectory and period of each kind of excitation, and the time the full sweep would
   take on the nonlinear plant with those workers.

    python bench/bench_bound_nonlinear.py [configs/trunk.yaml] [--workers 2] [--duration 2]
        [--corners 4] [--random 2] [--chirps 2] [--full] [--out DIR] [--figure PNG]

``--figure`` draws the two plants' ε against the reach on the subset (docs/img/bound_eps_reach.png).
"""

from __future__ import annotations

import argparse
import copy
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _tree_rss(pid: int) -> int:
    """Resident memory of ``pid`` and its descendants, bytes (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            ppid, pages = int(fields[1]), int(fields[21])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry))
        rss[int(entry)] = pages * os.sysconf("SC_PAGE_SIZE")
    total, stack = 0, [pid]
    while stack:
        p = stack.pop()
        total += rss.get(p, 0)
        stack += children.get(p, [])
    return total


def run(argv: list[str], log: Path) -> tuple[float, int, int]:
    """Run ``softtrack ARGV``: (wall s, peak tree RSS bytes, exit code)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "softtrack_cli.cli", *argv], cwd=ROOT, env=env,
                                stdout=out, stderr=subprocess.STDOUT)
        peak = [0]

        def poll() -> None:
            while proc.poll() is None:
                peak[0] = max(peak[0], _tree_rss(proc.pid))
                time.sleep(0.1)

        watcher = threading.Thread(target=poll, daemon=True)
        watcher.start()
        code = proc.wait()
        watcher.join()
    return time.perf_counter() - t0, peak[0], code


def read_bound(path: Path) -> dict:
    from softtrack_cli.artifacts import open_artifact

    art = open_artifact(path, "bound")
    data = art.read_all()
    import h5py

    with h5py.File(path, "r") as f:
        data["timing"] = dict(f["timing"].attrs)
    return data


def reach_of(data: dict):
    from softtrack_cli.bound.reach import EpsilonReach

    r = data["eps_reach"]
    return EpsilonReach(edges=np.asarray(r["edges_m"]), count=np.asarray(r["count"]),
                        eps_max=np.asarray(r["eps_max"]), eps_p95=np.asarray(r["eps_p95"]),
                        distance_max=float(r["distance_max_m"]))


def print_reach(label: str, reach) -> None:
    print(f"  ε against the tip's distance from rest, {label}:")
    print("    distance (mm)   steps   max ‖ε‖     95th pct")
    for lo, hi, n, mx, p in zip(reach.edges[:-1], reach.edges[1:], reach.count, reach.eps_max, reach.eps_p95):
        print(f"    {1e3 * lo:6.2f}–{1e3 * hi:6.2f}  {int(n):6d}   {mx:9.4g}   {p:9.4g}")


def prepare(base: dict, bound: dict, out: Path, name: str, log_dir: Path) -> Path:
    cfg = copy.deepcopy(base)
    cfg["bound"] = {**cfg.get("bound", {}), **bound}
    path = out / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    wall, _, code = run(["run", str(path), "--out", str(out / name), "--until", "reduce", "-q"], log_dir / f"{name}_setup.log")
    if code:
        raise SystemExit(f"setup of {name} failed (exit {code}); see {log_dir / f'{name}_setup.log'}")
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "trunk.yaml"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--corners", type=int, default=4, help="max_corners of the subset")
    ap.add_argument("--random", type=int, default=2)
    ap.add_argument("--chirps", type=int, default=2)
    ap.add_argument("--full", action="store_true", help="run the config's whole sweep on the nonlinear plant")
    ap.add_argument("--out", default="/tmp/bench_bound_nonlinear")
    ap.add_argument("--figure", default=None)
    ap.add_argument("--no-default", action="store_true", help="skip step 1 (the linear bound with the config's sweep)")
    args = ap.parse_args()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = yaml.safe_load(Path(args.config).read_text())
    base_dir = Path(args.config).resolve().parent
    for section in ("mesh",):  # relative paths of the config stay valid from the copy
        if isinstance(base.get(section), dict) and "path" in base[section]:
            base[section]["path"] = str(base_dir / base[section]["path"])
    from softtrack_cli.config import BoundSection

    default = BoundSection(**base.get("bound", {}))
    subset = {} if args.full else {"duration": args.duration, "max_corners": args.corners,
                                   "n_random": args.random, "n_chirp": args.chirps}
    print(f"config {args.config}; subset {subset or 'the whole sweep'}; nonlinear workers {args.workers}")

    # 1. the linear bound with the config's sweep
    wall_lin = float("nan") if args.no_default else linear_default(base, out)
    # 2., 3.
    subsets(base, subset, args, out, default, wall_lin)


def linear_default(base: dict, out: Path) -> float:
    """Step 1; returns its wall time."""
    cfg = prepare(base, {}, out, "linear_default", out)
    wall_lin, rss_lin, code = run(["bound", str(cfg), "--out", str(out / "linear_default"), "--force"],
                                  out / "linear_default.log")
    if code:
        raise SystemExit(f"linear bound failed (exit {code}); see {out / 'linear_default.log'}")
    lin = read_bound(out / "linear_default" / "bound.h5")
    print(f"\nlinear bound, the config's sweep ({int(lin['n_trajectories'])} trajectories × {int(lin['n_steps'])} "
          f"periods, accurate plant at {int(lin['substeps'])} substeps): wall {wall_lin:.1f} s "
          f"(stage {lin['timing'].get('stage_s', float('nan')):.1f} s), peak memory {rss_lin / 2**30:.2f} GB; "
          f"η = {float(lin['eta']):.4g}, c = {float(lin['workspace_level']):.4g}")
    print_reach("linear plant, the config's sweep", reach_of(lin))
    return wall_lin


def subsets(base: dict, subset: dict, args, out: Path, default, wall_lin: float) -> None:
    """Steps 2 and 3."""
    cfg = prepare(base, dict(subset), out, "linear_subset", out)
    wall_ls, _, code = run(["bound", str(cfg), "--out", str(out / "linear_subset"), "--force"], out / "linear_subset.log")
    if code:
        raise SystemExit(f"linear bound (subset) failed (exit {code})")
    lsub = read_bound(out / "linear_subset" / "bound.h5")
    cfg = prepare(base, dict(subset, plant="nonlinear", workers=args.workers), out, "nonlinear_subset", out)
    wall_nl, rss_nl, code = run(["bound", str(cfg), "--out", str(out / "nonlinear_subset"), "--force"],
                                out / "nonlinear_subset.log")
    if code:
        print((out / "nonlinear_subset.log").read_text()[-3000:])
        raise SystemExit(f"nonlinear bound failed (exit {code})")
    nl = read_bound(out / "nonlinear_subset" / "bound.h5")
    k, T = int(nl["n_trajectories"]), int(nl["n_steps"])
    st = nl["nonlinear"]
    print(f"\nthe subset: {k} trajectories × {T} periods")
    print(f"  linear (accurate plant, {int(lsub['substeps'])} substeps): wall {wall_ls:.1f} s; "
          f"η = {float(lsub['eta']):.4g}, c = {float(lsub['workspace_level']):.4g}")
    print(f"  nonlinear (corotational, {int(nl['substeps'])} substeps, {args.workers} workers): wall {wall_nl:.1f} s "
          f"(stage {nl['timing'].get('stage_s', float('nan')):.1f} s, CPU in the workers "
          f"{nl['timing'].get('nonlinear_cpu_s', float('nan')):.1f} s), peak memory {rss_nl / 2**30:.2f} GB; "
          f"η = {float(nl['eta']):.4g}, c = {float(nl['workspace_level']):.4g}")
    subst = int(st["substeps"])
    print(f"  Newton: {int(st['iterations']) / max(subst, 1):.2f} solves per substep over {subst} column-substeps, "
          f"{int(st['refactorisations'])} refactorisations ({int(st['refactorisations']) / (k * T):.2f} per "
          f"trajectory-period), {int(st['subdivisions'])} subdivided substeps, {int(st['line_searches'])} line "
          f"searches, at most {int(st['max_iterations'])} iterations in one substep")
    print_reach("linear plant, the subset", reach_of(lsub))
    print_reach("nonlinear plant, the subset", reach_of(nl))

    # 3. per kind, and the full sweep extrapolated
    from softtrack_cli.bound.nonlinear import BATCH_TRAJECTORIES

    m = int(np.size(nl["d_u"]["max"]))  # cables
    kinds = ["corner"] * min(2 ** m, args.corners if not args.full else default.max_corners) \
        + ["random"] * (args.random if not args.full else default.n_random) \
        + ["chirp"] * (args.chirps if not args.full else default.n_chirp)
    cpu = [v for key, v in sorted(nl["timing"].items()) if key.startswith("nonlinear_batch_")]
    per_kind: dict[str, list[float]] = {}
    for i, t in enumerate(cpu):
        cols = kinds[i * BATCH_TRAJECTORIES:(i + 1) * BATCH_TRAJECTORIES]
        if len(set(cols)) == 1:
            per_kind.setdefault(cols[0], []).append(t / (len(cols) * T))
    counts = {"corner": min(2 ** m, default.max_corners) if default.corners else 0, "random": default.n_random,
              "chirp": default.n_chirp}
    T_full = int(round(default.duration / float(base["assemble"]["h"])))
    total = 0.0
    print(f"\nCPU per trajectory and period on the nonlinear plant (from the subset's batches):")
    for kind, values in per_kind.items():
        c = float(np.mean(values))
        total += c * counts[kind] * T_full
        print(f"  {kind:7s} {c:.3f} s  × {counts[kind]} trajectories × {T_full} periods = {c * counts[kind] * T_full:.0f} s")
    if set(per_kind) >= {k_ for k_, n in counts.items() if n}:
        print(f"the config's sweep on the nonlinear plant: about {total:.0f} s of CPU, {total / args.workers / 60:.0f} min "
              f"wall on {args.workers} workers (the target 2 min × {total / args.workers / 120:.1f}), against "
              f"{wall_lin:.1f} s for the linear bound")

    if args.figure:
        from softtrack_cli.plots import plot_eps_reach

        plot_eps_reach(Path(args.figure), {"linear plant": reach_of(lsub), "nonlinear robot": reach_of(nl)},
                       {"linear plant": float(lsub["eta"]), "nonlinear robot": float(nl["eta"])})
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
