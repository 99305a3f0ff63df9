"""The tip on the wanted trajectory: the tracking targets, measured on a built design.

Runs ``softtrack run CONFIG --out OUT`` (unless ``--no-run``), then prints from its artifacts
and from runs of the design on the robot's exact sampled plant (model/modal_plant.py):

- the RMS error of the tip to the wanted trajectory for each scenario (sine, figure-8, ...),
  in mm and as a percentage of the trajectory's size, with the reference's own lag and how
  far the tip trails the reference;
- the point-to-point 2 % settling time from the move's start and the overshoot;
- the push recovery time;
- the fastest sine (of the sinusoid scenario's amplitude, along its axis) tracked with an RMS
  error below 5 % within the tension limits (a sweep in 0.25 Hz steps);
- the same design on every other model of ``certify.other_models`` (spectral radius, figures);
- the pipeline's wall time (the run).

    python bench/bench_tracking.py [CONFIG] [--out DIR] [--no-run] [--f-max HZ]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from softtrack_cli.threads import thread_limits  # noqa: E402


def sine_sweep(out: Path, config: Path, f_max: float, step: float = 0.25) -> list[tuple[float, float | None, str]]:
    """RMS (% of the amplitude) of a sine on the robot's exact plant, per frequency."""
    from softtrack_cli.artifacts import open_artifact
    from softtrack_cli.config import load_config
    from softtrack_cli.lmi.shaping import first_violation
    from softtrack_cli.model.modal_plant import ModalPlant
    from softtrack_cli.simulate.closed_loop import ActuatorLimits, simulate_closed_loop
    from softtrack_cli.simulate.scenarios import internal_rows, shape_reference, sinusoid
    from softtrack_cli.codecs.model import sampled_from_artifact
    from softtrack_cli.codecs.design import loop_from_artifacts

    cfg, _ = load_config(config)
    sampled = sampled_from_artifact(open_artifact(out / "model.h5", "assemble"))
    mech, h = sampled.mech, sampled.h
    design = loop_from_artifacts(open_artifact(out / "reduced.h5", "reduce"),
                                 open_artifact(out / "observer.h5", "synth-observer"),
                                 open_artifact(out / "controller.h5", "synth-controller"))
    limits = ActuatorLimits.from_mechanical(mech)
    plant = ModalPlant.from_mechanical(mech, h)
    sin = cfg.simulate.sinusoid
    amp, axis = (sin.amplitude, sin.axis) if sin is not None else (0.005, "x")
    internal = internal_rows(mech) if design.follows_model else ()
    margin = cfg.simulate.shaping.tension_margin
    rows = []
    f = step
    while f <= f_max + 1e-9 and f < 0.5 / h:
        sc = sinusoid(list(mech.tracked_names), amp, f, h, duration=max(3.0, 4.0 / f), axis=axis, lead=0.2)
        sh = shape_reference(design, sc.wanted, limits, internal=internal, margin=margin)
        if design.follows_model and first_violation(sh.s_star, (limits.u_min, limits.u_max)) is not None:
            rows.append((f, None, "needs more than the cables give"))
        else:
            res = simulate_closed_loop(design, plant, sh.s_star, limits)
            tip = [i for i, n in enumerate(mech.tracked_names) if n.startswith("tip.")]
            e = res.y_t[sc.start:, tip] - sc.wanted[sc.start:, tip]
            rows.append((f, 100 * float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) / amp, ""))
        f += step
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "trunk.yaml"))
    ap.add_argument("--out", default=None, help="artifact folder (default build/bench_tracking/<name>)")
    ap.add_argument("--no-run", action="store_true", help="read an existing build")
    ap.add_argument("--f-max", type=float, default=6.0, help="highest sine frequency of the sweep, Hz")
    args = ap.parse_args()
    config = Path(args.config)
    out = Path(args.out) if args.out else ROOT / "build" / "bench_tracking" / config.stem
    if not args.no_run:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "softtrack_cli.cli", "run", str(config), "--out", str(out), "--force"],
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        print(f"softtrack run --force: {wall:.1f} s (exit {proc.returncode})")
        if proc.returncode not in (0, 1):
            print(proc.stderr)
            raise SystemExit(proc.returncode)
    metrics = yaml.safe_load((out / "metrics.yaml").read_text())
    cert = yaml.safe_load((out / "certificate.yaml").read_text())
    print(f"\nverdict: {cert['verdict']}; manifold {cert['iss']['percent_of_workspace']:.3g} % of c; "
          f"robot loop ρ = {cert['full_order']['accurate_plant']['spectral_radius']:.5f}")
    print("\nscenario            size (mm)  tip−wanted (mm)   % of size  ref−wanted (mm)  tip−ref (mm)  settling (s)  overshoot  push (s)")
    fmt = lambda v, k=1e3: "—" if v is None else f"{k * v:.3g}"  # noqa: E731
    for name, entry in metrics.items():
        cl = entry["closed_loop"]
        amp = entry.get("amplitude")
        tip = [a for a in cl["axes"] if a.startswith("tip.")]
        settle = [cl["axes"][a]["settling_time"] for a in tip if cl["axes"][a]["settling_time"] is not None]
        over = [cl["axes"][a]["overshoot"] for a in tip if cl["axes"][a]["overshoot"] is not None]
        push = cl.get("push") or {}
        rms = cl.get("tip_rms_error")
        percent = "—" if not amp or rms is None else "%.3g %%" % (100 * rms / amp)
        settling = "—" if not settle or entry["kind"] == "push" else "%.2f" % max(settle)
        overshoot = "—" if not over or entry["kind"] == "push" else "%.1f %%" % (100 * max(over))
        recovery = "—" if not push else ("%.2f" % push["recovery_time"] if push.get("recovered") else "no")
        print(f"{name:<18} {fmt(amp):>10} {fmt(rms):>16} {percent:>11} {fmt(cl.get('reference_rms_error')):>16} "
              f"{fmt(cl.get('tip_rms_error_reference')):>13} {settling:>13} {overshoot:>10} {recovery:>9}")
    for name, om in (cert.get("other_models") or {}).items():
        f1 = om["frequencies_hz"][0] if om["frequencies_hz"] else float("nan")
        state = "stable" if om["stable"] else "UNSTABLE"
        print(f"\nother model {name!r}: {om['dofs']} DOFs, f1 {f1:.3f} Hz, loop ρ = {om['spectral_radius']:.5f} ({state})")
        for sc_name, v in om["scenarios"].items():
            rms = v.get("tip_rms_error")
            amp = v.get("amplitude")
            text = "—" if rms is None else "%.3g mm" % (1e3 * rms)
            if amp and rms is not None:
                text += " (%.3g %%)" % (100 * rms / amp)
            if v.get("settling_time") is not None:
                text += ", settling %.2f s" % v["settling_time"]
            if v.get("push_recovery_time") is not None:
                text += ", push recovered in %.2f s" % v["push_recovery_time"]
            print(f"  {sc_name:<18} tip RMS {text}")
    with thread_limits():
        sweep = sine_sweep(out, config, args.f_max)
    print("\nsine sweep on the robot's exact plant (RMS % of the amplitude):")
    best = None
    for f, rms, note in sweep:
        print(f"  {f:5.2f} Hz: {'—' if rms is None else '%.3g %%' % rms} {note}")
        if rms is not None and rms < 5.0:
            best = f
    print(f"fastest sine tracked with RMS < 5 %: {best if best is not None else 'none'} Hz")


if __name__ == "__main__":
    main()
