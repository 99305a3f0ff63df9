"""The workspace sweep on the nonlinear (corotational) robot (method.md §10, issue 16).

Along ``--directions`` directions in the tip's x–y plane (0°, 360/N°, …), the largest reach at
which the certified loop brings the tip of the nonlinear plant to within ``--tolerance``
(0.1 mm) of a target at that reach: a point-to-point move from rest shaped as stage simulate
shapes it (minimum-jerk, ``move_time: auto``, the config's reference, margin and internal
rows), then a hold of ``--hold`` s; the error is the largest tip distance to the target over
the last ``--window`` s of the hold. The reach is bisected (``--steps`` midpoints) between
``--lo`` and the reference model's static reach along the direction within the tension box
less the shaping's margin: beyond it no shaped input holds the target within the limits (the
tension limit: only its shaping is checked, not run). A midpoint whose shaped input needs more than the cables give
fails as the tension limit; one whose tip is farther than the tolerance, as the settling
error (marked when a cable sat at a limit in the window).

Beside it, the linear static workspace along the same direction: the largest static tip
displacement of the full linear model ``G = C_t K⁻¹ Hᵀ`` within the tension box with the tip
in the plane (``tip.z`` held at 0 as the loop holds it, the internal rows free), by linear
programming (simulate/workspace_sweep.py ``static_reach``), and the projection reach with
``tip.z`` free (scenarios.py ``linear_reach``: what bound's quasi-static radius measures).

The nonlinear plant is built once (equilibrium, factorisation at it) and every run starts
from its rest state (a fresh state shares that matrix). Prints a table and the time, writes
``workspace_sweep.png`` (polar plot) and ``workspace_sweep.yaml`` to the artifact folder.

    python bench/bench_workspace.py [CONFIG] [--out build/trunk] [--directions 8] [--steps 5]

Reads the artifacts of ``softtrack run CONFIG --out DIR`` (mesh, assemble, reduce, bound,
synth-observer, synth-controller).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", nargs="?", default="configs/trunk.yaml", help="the config the artifacts come from")
    ap.add_argument("--out", default="build/trunk", help="artifact folder of `softtrack run CONFIG --out DIR`")
    ap.add_argument("--directions", type=int, default=8, help="directions in the tip's x–y plane")
    ap.add_argument("--steps", type=int, default=5, help="bisection midpoints per direction")
    ap.add_argument("--lo", type=float, default=2e-3, help="bottom of the bracket, m")
    ap.add_argument("--hold", type=float, default=3.0, help="hold after the move, s")
    ap.add_argument("--window", type=float, default=0.5, help="the error is judged over the hold's last WINDOW s")
    ap.add_argument("--tolerance", type=float, default=1e-4, help="largest tip distance to the target, m")
    args = ap.parse_args()

    from softtrack_cli.threads import thread_limits

    with thread_limits():
        run(args)


def run(args) -> None:
    import yaml

    from softtrack_cli.artifacts import artifact_path, open_artifact, write_text_atomic
    from softtrack_cli.config import load_config
    from softtrack_cli.errors import ConfigError
    from softtrack_cli.plots import plot_workspace_sweep
    from softtrack_cli.simulate.closed_loop import ActuatorLimits
    from softtrack_cli.simulate.nonlinear_plant import NewtonFailure, StepperStats
    from softtrack_cli.simulate.scenarios import (internal_rows, linear_reach, reference_kind, run_scenario,
                                                  static_gain, tip_rows)
    from softtrack_cli.simulate.workspace_sweep import Trial, bisect_reach, plane_directions, static_reach
    from softtrack_cli.codecs.model import sampled_from_artifact
    from softtrack_cli.codecs.mesh import body_from_payload
    from softtrack_cli.stages.nonlinear_setup import nonlinear_plant
    from softtrack_cli.stages.scenario_setup import shaped_scenarios
    from softtrack_cli.codecs.design import loop_from_artifacts

    t_start, c_start = time.perf_counter(), time.process_time()
    config_path = Path(args.config)
    out = Path(args.out)
    config, _ = load_config(config_path)
    op = lambda stage: open_artifact(artifact_path(out, stage), stage)  # noqa: E731
    sampled = sampled_from_artifact(op("assemble"))
    mech, h = sampled.mech, sampled.h
    design = loop_from_artifacts(op("reduce"), op("synth-observer"), op("synth-controller"))
    bound_ws = op("bound").read("workspace")
    sim = config.simulate
    names = list(mech.tracked_names)
    limits = ActuatorLimits.from_mechanical(mech)
    G = static_gain(mech)
    kind = reference_kind(design)
    internal = internal_rows(mech) if (kind == "model-following" and sim.shaping.internal_rows) else ()
    margin = float(sim.shaping.tension_margin)
    rows = tip_rows(names, sim.marker)
    if rows[0] is None or rows[1] is None:
        raise SystemExit(f"{sim.marker}.x and {sim.marker}.y must be tracked outputs (tracked: {names})")
    if kind == "model-following":  # s* are tensions: the reference model's static gain in the box less the margin
        r = design.A_s.shape[0]
        G_top = design.C_s @ np.linalg.solve(np.eye(r) - design.A_s, design.B_s)
        box_top = (limits.u_min + margin, limits.u_max - margin)
    else:
        G_top, box_top = G, (limits.u_min, limits.u_max)
    feedforward = design.feedforward is not None if sim.feedforward is None else bool(sim.feedforward)
    loop_options = dict(feedforward=feedforward, anti_windup=sim.anti_windup,
                        back_calculation_gain=sim.back_calculation_gain,
                        noise_std=sim.noise_std if sim.noise_std > 0 else None, seed=sim.seed)

    t0 = time.perf_counter()
    plant = nonlinear_plant(config, body_from_payload(op("mesh")), mech, h, where="bench_workspace",
                            W=design.reduced.W)
    t_build = time.perf_counter() - t0
    n_window = int(round(args.window / h)) + 1
    print(f"{config.name}: {config.assemble.element}, n = {mech.n} DOFs, h = {h} s; nonlinear plant built once in "
          f"{t_build:.2f} s ({plant.stepper.substeps} substeps); {kind} reference, tension margin {margin} N; "
          f"bound's quasi-static radius {1e3 * float(bound_ws['static_radius_m']):.1f} mm")
    print(f"tolerance {1e3 * args.tolerance:g} mm over the last {args.window:g} s ({n_window} samples) of a "
          f"{args.hold:g} s hold; {args.steps} bisection steps from {1e3 * args.lo:g} mm", flush=True)

    def shaped_move(target):
        """The move to ``target`` shaped as stage simulate shapes it (ConfigError: the limits)."""
        p2p = sim.point_to_point.model_copy(update={"targets": [tuple(float(x) for x in target)],
                                                    "hold": args.hold, "move_time": "auto"})
        cfg = config.model_copy(update={"simulate": sim.model_copy(update={
            "point_to_point": p2p, "push": None, "sinusoid": None, "beyond_workspace": None,
            "trajectories": []})})
        (item,) = shaped_scenarios(cfg, config_path.parent, mech, design, limits, G)
        return item

    def make_test(d):
        def test(reach: float) -> Trial:
            target = reach * d
            c0 = time.process_time()
            try:
                item = shaped_move(target)
            except ConfigError as exc:
                print(f"    {1e3 * reach:7.3f} mm: tension limit ({exc})", flush=True)
                return Trial(reach, False, "tension limit")
            sc = item.scenario
            plant.stepper.stats = StepperStats()
            try:
                res = run_scenario(sc, design, plant, limits, s_star=item.s_star, **loop_options)
            except NewtonFailure as exc:
                print(f"    {1e3 * reach:7.3f} mm: Newton failure ({exc})", flush=True)
                return Trial(reach, False, "Newton failure")
            tip = np.column_stack([res.y_t[:, j] if j is not None else np.zeros(res.y_t.shape[0]) for j in rows])
            dist = np.linalg.norm(tip[-n_window:] - target[None, :], axis=1)
            err = float(dist.max())
            saturated = bool(np.any(res.saturation[-(n_window - 1):]))
            ok = err <= args.tolerance
            reason = None if ok else ("settling error, a cable at its limit" if saturated else "settling error")
            worst = tip[-n_window:][int(np.argmax(dist))] - target
            print(f"    {1e3 * reach:7.3f} mm: {'holds' if ok else 'fails'}: tip {1e3 * err:.4f} mm from the target "
                  f"(x, y, z off by {', '.join(f'{1e3 * v:+.3f}' for v in worst)} mm), move {sc.info['move_time']:.2f} s, "
                  f"tensions {res.tension.min():.3f}–{res.tension.max():.3f} N"
                  f"{', saturated in the window' if saturated else ''}; {sc.T} periods in "
                  f"{time.process_time() - c0:.1f} s CPU", flush=True)
            return Trial(reach, ok, reason, err)
        return test

    dirs = plane_directions(args.directions)
    angles = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0])) % 360.0
    table = []
    for angle, d in zip(angles, dirs):
        e_top = np.zeros(len(names))
        for axis, row in enumerate(rows):
            if row is not None:
                e_top[row] = d[axis]
        linear = static_reach(G, limits.u_min, limits.u_max, e_top, free=internal)
        projection = linear_reach(G, limits, d, names, sim.marker)
        hi = static_reach(G_top, *box_top, e_top, free=internal)
        c0 = time.process_time()
        print(f"{angle:5.1f}°: linear static reach {1e3 * linear:.2f} mm ({sim.marker}.z free: "
              f"{1e3 * projection:.2f} mm); bracket [{1e3 * args.lo:g}, {1e3 * hi:.2f}] mm", flush=True)
        try:  # the bracket's top is the tension limit (not run): the shaping says so
            with np.errstate(over="ignore"):  # the infeasible shaping QP overflows a norm on its way to failing
                shaped_move(hi * d)
            print(f"    warning: the shaped move to the bracket top {1e3 * hi:.2f} mm stays within the limits",
                  flush=True)
        except ConfigError:
            pass
        if hi <= args.lo:
            search = None
            reach, failed, reason, n_runs = None, hi, "tension limit", 0
        else:
            search = bisect_reach(make_test(d), args.lo, hi, args.steps, hi_reason="tension limit")
            reach, failed, reason, n_runs = search.reach, search.failed, search.reason, len(search.trials)
        table.append({"direction_deg": float(angle), "nonlinear_reach_m": reach, "first_failure_m": float(failed),
                      "stopped_by": reason, "linear_static_reach_m": float(linear),
                      "linear_projection_reach_m": float(projection), "bracket_top_m": float(hi),
                      "trials": [] if search is None else [
                          {"reach_m": float(t.reach), "holds": bool(t.passed), "reason": t.reason,
                           "error_m": t.error} for t in search.trials],
                      "cpu_s": time.process_time() - c0, "runs": n_runs})

    wall, cpu = time.perf_counter() - t_start, time.process_time() - c_start
    print()
    head = ["direction", "nonlinear certified reach (mm)", "first failure (mm)", "linear static (mm)",
            "linear, z free (mm)", "stopped by"]
    lines = [[f"{r['direction_deg']:.0f}°", "< %.2f" % (1e3 * r["first_failure_m"]) if r["nonlinear_reach_m"] is None
              else f"{1e3 * r['nonlinear_reach_m']:.2f}", f"{1e3 * r['first_failure_m']:.2f}",
              f"{1e3 * r['linear_static_reach_m']:.2f}", f"{1e3 * r['linear_projection_reach_m']:.2f}",
              r["stopped_by"]] for r in table]
    widths = [max(len(head[i]), *(len(l[i]) for l in lines)) for i in range(len(head))]
    print(" | ".join(h_.ljust(w) for h_, w in zip(head, widths)))
    print("-|-".join("-" * w for w in widths))
    for l in lines:
        print(" | ".join(c.ljust(w) for c, w in zip(l, widths)))
    print(f"\n{sum(r['runs'] for r in table)} runs in {wall:.0f} s wall ({cpu:.0f} s CPU)")

    png = plot_workspace_sweep(out / "workspace_sweep.png", angles, [r["nonlinear_reach_m"] for r in table],
                               [r["first_failure_m"] for r in table], [r["linear_static_reach_m"] for r in table],
                               marker=sim.marker)
    record = {"config": str(config_path), "artifacts": str(out), "tolerance_m": args.tolerance, "hold_s": args.hold,
              "window_s": args.window, "steps": args.steps, "lo_m": args.lo, "directions": table,
              "upstream": {s: op(s).content_hash for s in ("mesh", "assemble", "reduce", "bound", "synth-observer",
                                                          "synth-controller")}}
    path = out / "workspace_sweep.yaml"
    write_text_atomic(path, yaml.safe_dump(record, sort_keys=False))
    print(f"wrote {png}, {path}")


if __name__ == "__main__":
    main()
