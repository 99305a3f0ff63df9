"""Benchmark and bar check of the closed-loop simulation (method.md §8, issue 7).

Reads the artifacts of the default trunk (``softtrack mesh/assemble/reduce/synth-observer/
synth-controller configs/trunk.yaml --out OUT``; the Makefile's OUT is ``build/trunk``) and:

1. times the impulse responses of the accurate plant (generalised-α, with bound's substeps
   and ρ∞ when ``bound.h5`` is there), from rest and continued from bound's, then 10 s of
   robot time (250 periods at 25 Hz) of the loop on that plant and on the backward-Euler
   design-model plant, against real time (target ≥ 100×);
2. times one period of each plant against one sparse solve with the factor of S
   (``S = M + hD + h²K`` for backward Euler, ``S_α`` for one generalised-α substep; target:
   one backward-Euler step ≤ 1.5 solves, one accurate period ≤ 1.5 × substeps solves);
3. runs the bar scenarios with tension limits on and feedforward off: a point-to-point
   target (steady-state error < 0.1 mm), the 10 mm push once on target (recovered within
   2 s), and reports RMS, settling, overshoot, |u|, saturation, plus the open-loop baseline.

    /work/venv/bin/python bench/bench_simulate.py [--out build/trunk] [--target 0.01 0 0]
        [--push-mm 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from softtrack_cli.artifacts import artifact_path, open_artifact
from softtrack_cli.threads import thread_limits
from softtrack_cli.model.loads import force_directions, point_load
from softtrack_cli.simulate.closed_loop import ActuatorLimits, simulate_closed_loop
from softtrack_cli.simulate.loop_plants import FullOrderPlant, ImpulseResponsePlant
from softtrack_cli.simulate.metrics import scenario_metrics
from softtrack_cli.simulate.scenarios import (
    point_to_point,
    push_on_target,
    run_baseline,
    run_scenario,
    static_gain,
)
from softtrack_cli.codecs.model import sampled_from_artifact
from softtrack_cli.codecs.impulse import impulse_from_artifact
from softtrack_cli.codecs.design import loop_from_artifacts


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def push_force_for(mech, target_mm: float, axis: int = 0) -> float:
    """Static tip force (N) along ``axis`` that moves the tip by ``target_mm`` (open cables)."""
    from softtrack_cli.linsolve import factorize
    import scipy.sparse as sp

    L = point_load(mech)
    fac = factorize(sp.csc_matrix(mech.K), spd=True)
    q = fac.solve(L.toarray()[:, axis])
    row = list(mech.tracked_names).index(f"tip.{'xyz'[axis]}")
    return target_mm * 1e-3 / float((mech.C_t @ q)[row])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="build/trunk", help="artifact folder of the trunk pipeline")
    # 5 mm: with λ0 = 0.1 N and z = 0, saddle = 0 tracked, a 10 mm x target needs the opposite
    # cable at λ0 − 0.165 N < 0 (outside the linear workspace of the default trunk)
    ap.add_argument("--target", type=float, nargs=3, default=[0.005, 0.0, 0.0], help="tip target, m")
    ap.add_argument("--push-mm", type=float, default=10.0, help="static tip displacement of the push")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    out = Path(args.out)

    arts = {s: open_artifact(artifact_path(out, s), s)
            for s in ("assemble", "reduce", "synth-observer", "synth-controller")}
    sampled = sampled_from_artifact(arts["assemble"])
    mech, h = sampled.mech, sampled.h
    design = loop_from_artifacts(arts["reduce"], arts["synth-observer"], arts["synth-controller"])
    limits = ActuatorLimits.from_mechanical(mech)
    names = mech.tracked_names
    print(f"trunk: n = {mech.n} DOFs (2n = {2 * mech.n}), m = {mech.m}, r = {design.r}, "
          f"tracked {list(names)}, h = {h} s")

    # the plant bound used (its substeps and ρ∞), and its impulse response of the cables
    prefix, plant_options = None, {}
    if artifact_path(out, "bound").exists():
        bound = open_artifact(artifact_path(out, "bound"), "bound")
        plant_options = {"substeps": int(bound.read("substeps")), "rho_inf": float(bound.read("rho_inf"))}
        prefix = impulse_from_artifact(bound)
    t0 = time.perf_counter()
    # the push below is along y only: one load column (as stage simulate builds it)
    plant = FullOrderPlant.accurate(mech, h, load=point_load(mech), W=design.reduced.W,
                                    force_basis=force_directions([np.array([0.0, 1.0, 0.0])]), **plant_options)
    be = FullOrderPlant.backward_euler(mech, h, W=design.reduced.W)
    print(f"plants built (factorisations) in {time.perf_counter() - t0:.2f} s; accurate plant: "
          f"{plant.stepper.substeps} substeps, ρ∞ = {plant.stepper.rho_inf}")

    t0 = time.perf_counter()
    fast = ImpulseResponsePlant.from_plant(plant)
    t_imp = time.perf_counter() - t0
    print(f"impulse responses of the accurate plant: J = {fast.periods} periods "
          f"({fast.periods * h:.1f} s), tail {fast.tail:.1e}, computed from rest in {t_imp:.2f} s "
          f"({fast.periods * plant.stepper.substeps} solves with {mech.m + plant.n_force} right-hand sides)")
    if prefix is not None and prefix.substeps == plant.stepper.substeps:
        t0 = time.perf_counter()
        continued = ImpulseResponsePlant.from_plant(plant, start=prefix)
        t_cont = time.perf_counter() - t0
        gap = np.abs(continued.markov - fast.markov).max() / np.abs(fast.markov).max()
        print(f"    continued from bound's {prefix.periods} periods of the cables: {t_cont:.2f} s "
              f"(max |ΔY| / max |Y| = {gap:.1e})")

    # ---- 1. 10 s of robot time
    T = int(round(10.0 / h))
    s_star = np.zeros((T, design.B_s.shape[1]))
    s_star[:, list(names).index("tip.x")] = args.target[0]
    ref_run = simulate_closed_loop(design, plant, s_star, limits)
    fast_run = simulate_closed_loop(design, fast, s_star, limits)
    diff = np.abs(ref_run.y_t - fast_run.y_t).max() / np.abs(ref_run.y_t).max()
    print(f"    impulse-response plant against the stepped accurate plant: max |Δy_t| / max |y_t| = {diff:.1e}")
    for label, p in (("impulse-response", fast), ("accurate stepped", plant), ("backward-euler", be)):
        dt = best_of(lambda: simulate_closed_loop(design, p, s_star, limits), args.repeats)
        print(f"[1] {label:15s} 10 s of robot time ({T} periods): {dt:.3f} s, "
              f"{10.0 / dt:.0f}× real time, {1e3 * dt / T:.2f} ms per period")

    # ---- 2. one period against one solve with S
    state = plant.initial()
    u = np.zeros(mech.m)
    n_rep = 50
    t_step = best_of(lambda: [plant.step(state, u) for _ in range(n_rep)], args.repeats) / n_rep
    rhs = np.random.default_rng(0).standard_normal((mech.n, 1))
    fac_a = plant.stepper._S_factor
    t_solve_a = best_of(lambda: [fac_a.solve(rhs) for _ in range(n_rep)], args.repeats) / n_rep
    x = be.initial()
    t_be = best_of(lambda: [be.step(x, u) for _ in range(n_rep)], args.repeats) / n_rep
    t_solve_s = best_of(lambda: [be.stepper.solve_S(rhs) for _ in range(n_rep)], args.repeats) / n_rep
    k = plant.stepper.substeps
    print(f"[2] backward Euler: one step {1e3 * t_be:.3f} ms, one solve with S {1e3 * t_solve_s:.3f} ms "
          f"→ {t_be / t_solve_s:.2f} solves per step (target ≤ 1.5)")
    t_fast = best_of(lambda: [fast.outputs(fast.step(fast.initial(), u)) for _ in range(n_rep)],
                     args.repeats) / n_rep
    print(f"    impulse-response plant: one period (step + outputs) {1e3 * t_fast:.3f} ms → "
          f"{t_fast / t_solve_s:.2f} of one solve with S (target ≤ 1.5)")
    print(f"    accurate: one period {1e3 * t_step:.3f} ms = {k} substeps; one solve with S_α "
          f"{1e3 * t_solve_a:.3f} ms → {t_step / (k * t_solve_a):.2f} × the {k} solves "
          f"({t_step / t_solve_a:.1f} solves per period)")

    # ---- 3. the bar: limits on, feedforward off
    target = np.asarray(args.target)
    sc = point_to_point(names, target[None, :], h, hold=6.0)
    res = run_scenario(sc, design, fast, limits, feedforward=False)
    m = scenario_metrics(res, sc.wanted, names)
    print(f"[3] point to point {target * 1e3} mm (accurate plant, limits on, feedforward off):")
    for a in m.axes:
        st = "—" if a.settling_time is None else f"{a.settling_time:.2f} s"
        ov = "—" if a.overshoot is None else f"{100 * a.overshoot:.1f} %"
        print(f"    {a.name:8s} RMS {1e3 * a.rms_error:.3f} mm, steady {1e3 * a.steady_state_error:.2e} mm, "
              f"settling {st}, overshoot {ov}, RMS vs reference {1e3 * a.rms_error_reference:.3f} mm")
    print(f"    |u| ≤ {m.max_abs_u:.3f} N, saturation per cable {np.round(m.saturation_fraction, 3).tolist()}, "
          f"finite {m.finite}")
    # the push: 0.2 s on the tip along y, scaled so that the open-loop peak deviation is
    # --push-mm (the model is linear, so one trial run fixes the scale)
    F = push_force_for(mech, args.push_mm, axis=1)
    trial = push_on_target(names, target, [0.0, F, 0.0], h, settle=4.0, duration=0.2, after=4.0)
    peak = scenario_metrics(run_baseline(trial, fast, limits, static_gain(mech)), trial.wanted, names,
                            push=trial.push).push.peak_deviation
    F *= args.push_mm * 1e-3 / peak
    scp = push_on_target(names, target, [0.0, F, 0.0], h, settle=4.0, duration=0.2, after=4.0)
    resp = run_scenario(scp, design, fast, limits, feedforward=False)
    mp = scenario_metrics(resp, scp.wanted, names, push=scp.push)
    print(f"    push {F:.4f} N along y for 0.2 s: peak deviation {1e3 * mp.push.peak_deviation:.2f} mm, "
          f"recovery (2 % of peak) {mp.push.recovery_time} s, |u| ≤ {mp.max_abs_u:.3f} N, "
          f"saturation {np.round(mp.saturation_fraction, 3).tolist()}")
    mp5 = scenario_metrics(resp, scp.wanted, names, push=scp.push, recovery_tolerance=1e-4)
    print(f"    recovery to 0.1 mm: {mp5.push.recovery_time} s")
    ol = run_baseline(scp, fast, limits, static_gain(mech))
    mo = scenario_metrics(ol, scp.wanted, names, push=scp.push)
    print(f"    open-loop baseline: RMS tip.x {1e3 * mo.axis('tip.x').rms_error:.3f} mm, overshoot "
          f"{mo.axis('tip.x').overshoot}, peak push deviation {1e3 * mo.push.peak_deviation:.2f} mm, "
          f"recovery {mo.push.recovery_time} s")


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
