"""Benchmark of the nonlinear (corotational) plant on the trunk (method.md §10, issue 16).

Reads the artifacts of the default trunk (``softtrack run configs/trunk.yaml``; the
Makefile's OUT is ``build/trunk``) and the config for the material, then prints:

1. the costs of the parts: the equilibrium under the pretension, the plant's construction,
   one residual evaluation (the forces of every element), one solve with the
   iteration matrix, one refactorisation (tangent assembly and factorisation), the batched
   polar decomposition against ``numpy.linalg.svd``;
2. the closed-loop scenarios of the config (point to point, push, sinusoid of 10 s, beyond
   the workspace) on the nonlinear plant: wall time, ms per period against the 40 ms of real
   time, solves per substep, refactorisations, subdivisions; the largest tip difference to
   the linear accurate plant (20 substeps), and with ``--accuracy`` to the nonlinear plant at
   20 substeps (the error of the default substeps);
3. with ``--bound N``: ``N`` of bound's workspace trajectories (the first N of the 64, corner
   steps first) integrated together for ``--bound-periods`` periods: ms per
   trajectory-period, solves per substep, peak memory, and the extrapolation to bound's 64
   trajectories of 10 s on two worker processes.

    python bench/bench_nonlinear.py [--out build/trunk] [--config configs/trunk.yaml]
        [--substeps 5] [--scenarios sinusoid push] [--accuracy] [--bound 8 --bound-periods 50]

Scenario and batch times are CPU seconds of this process (``time.process_time``: robust to
other work on a shared machine); use ``farm-bench`` for whole-process figures.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np


def timed(fn, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="build/trunk", help="artifact folder of the trunk pipeline")
    ap.add_argument("--config", default="configs/trunk.yaml", help="the config the artifacts come from")
    ap.add_argument("--substeps", type=int, default=None, help="nonlinear substeps (default: the plant's)")
    ap.add_argument("--scenarios", nargs="*", default=["point-to-point", "push", "sinusoid", "beyond-workspace"])
    ap.add_argument("--accuracy", action="store_true", help="also run each scenario at 20 substeps")
    ap.add_argument("--no-reference", action="store_true", help="skip the linear plant's run of each scenario")
    ap.add_argument("--bound", type=int, default=0, help="bound trajectories integrated together")
    ap.add_argument("--bound-periods", type=int, default=50)
    args = ap.parse_args()

    from softtrack_cli.threads import thread_limits

    with thread_limits():
        run(args)


def run(args) -> None:
    from softtrack_cli.artifacts import artifact_path, open_artifact
    from softtrack_cli.config import load_config
    from softtrack_cli.fem.corotational import polar_rotations, solve_equilibrium
    from softtrack_cli.model.loads import force_directions, point_load
    from softtrack_cli.simulate.closed_loop import ActuatorLimits
    from softtrack_cli.simulate.loop_plants import FullOrderPlant
    from softtrack_cli.simulate.nonlinear_plant import DEFAULT_NONLINEAR_SUBSTEPS, CorotationalPlant
    from softtrack_cli.simulate.scenarios import run_scenario, static_gain
    from softtrack_cli.codecs.model import sampled_from_artifact
    from softtrack_cli.codecs.mesh import body_from_payload
    from softtrack_cli.stages.nonlinear_setup import nonlinear_body
    from softtrack_cli.stages.scenario_setup import shaped_scenarios
    from softtrack_cli.codecs.design import loop_from_artifacts

    out = Path(args.out)
    config, _ = load_config(Path(args.config))
    mat = config.material
    op = lambda stage: open_artifact(artifact_path(out, stage), stage)  # noqa: E731
    mesh = body_from_payload(op("mesh"))
    sampled = sampled_from_artifact(op("assemble"))
    mech, h = sampled.mech, sampled.h
    design = loop_from_artifacts(op("reduce"), op("synth-observer"), op("synth-controller"))
    substeps = DEFAULT_NONLINEAR_SUBSTEPS if args.substeps is None else args.substeps
    print(f"trunk: {config.assemble.element}, {len(mesh.nodes)} vertices, {len(mesh.tets)} tetrahedra, n = {mech.n} DOFs, h = {h} s, "
          f"{substeps} substeps")

    # 1. the parts ---------------------------------------------------------------------
    t0 = time.perf_counter()
    body = nonlinear_body(config, mesh, mech)
    t_body = time.perf_counter() - t0
    t0 = time.perf_counter()
    eq = solve_equilibrium(body, mech.pretension, start=mech.equilibrium)
    t_eq = time.perf_counter() - t0
    print(f"body {1e3 * t_body:.0f} ms; equilibrium under λ0 = {mech.pretension.tolist()} N: {eq.iterations} "
          f"Newton iterations, {1e3 * t_eq:.0f} ms, max |u0| = {1e3 * np.abs(eq.u).max():.3f} mm")
    t0 = time.perf_counter()
    plant = CorotationalPlant.build(body, mech, h, substeps=substeps, equilibrium=eq, W=design.reduced.W)
    print(f"plant construction (tangent at u0, factorisation): {1e3 * (time.perf_counter() - t0):.0f} ms")
    st = plant.stepper
    el = body.elasticity
    rng = np.random.default_rng(0)
    state = st.rest_state(1)
    ua = state.u + 1e-4 * rng.standard_normal(state.u.shape) * 0
    va = 1e-3 * rng.standard_normal(state.u.shape)
    W = np.zeros((st.m, 1))
    Rd = st._R0
    t_res = timed(lambda: st._balance(ua, va, np.zeros_like(ua), W, Rd), 5)
    t_solve = timed(lambda: st._shared.factor.solve(va[:, 0]), 5)
    F = el.element_state(ua).F
    t_polar = timed(lambda: polar_rotations(F), 5)
    Fs = np.ascontiguousarray(np.moveaxis(F[:, :, :, 0], 2, 0))
    t_svd = timed(lambda: np.linalg.svd(Fs), 3)
    t_ref = timed(lambda: st._new_matrix(ua[:, 0]), 2)
    print(f"one residual evaluation {1e3 * t_res:.2f} ms (polar of {el.n_cells} cells of {el.n_elements} elements "
          f"{1e3 * t_polar:.2f} ms; batched SVD {1e3 * t_svd:.1f} ms); one solve ({st._shared.factor.backend}) "
          f"{1e3 * t_solve:.2f} ms; one refactorisation {1e3 * t_ref:.0f} ms")

    # 2. the scenarios -------------------------------------------------------------------
    names = list(mech.tracked_names)
    limits = ActuatorLimits.from_mechanical(mech)
    # the built-in scenarios, shaped as stage simulate shapes them (the wanted trajectories of
    # simulate.trajectories are left out: the benchmark times the four built-in ones)
    cfg = config.model_copy(update={"simulate": config.simulate.model_copy(update={"trajectories": []})})
    shaped = {item.scenario.name: item for item in shaped_scenarios(cfg, Path(args.config).parent, mech, design,
                                                                    limits, static_gain(mech))}
    scenarios = [shaped[n].scenario for n in args.scenarios if n in shaped]
    load = point_load(mech, marker=config.simulate.marker)
    basis = force_directions([sc.push.force for sc in scenarios if sc.push is not None])
    linear = FullOrderPlant.accurate(mech, h, substeps=config.plant.substeps, rho_inf=config.plant.rho_inf,
                                     load=load, force_basis=basis, W=design.reduced.W, threads=1)
    for sc in scenarios:
        nl = CorotationalPlant.build(body, mech, h, substeps=substeps, equilibrium=eq, load=load,
                                     force_basis=basis, W=design.reduced.W)
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_scenario(sc, design, nl, limits, s_star=shaped[sc.name].s_star)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        s = nl.stepper.stats
        reach = 1e3 * np.linalg.norm(res.y_t[:, :3], axis=1).max()
        line = (f"{sc.name}: {sc.T} periods ({sc.T * h:.1f} s) in {cpu:.2f} s of CPU = {1e3 * cpu / sc.T:.1f} ms/period "
                f"({sc.T * h / cpu:.2f}× real time; wall {wall:.2f} s); {s.iterations / s.substeps:.2f} solves/substep, "
                f"{s.refactorisations} refactorisations, {s.subdivisions} subdivisions, {s.line_searches} line searches; "
                f"tip reach {reach:.2f} mm")
        if not args.no_reference:
            ref = run_scenario(sc, design, linear, limits, s_star=shaped[sc.name].s_star)
            line += f", max |tip − linear (20 substeps)| {1e3 * np.abs(res.y_t[:, :3] - ref.y_t[:, :3]).max():.4f} mm"
        if args.accuracy:
            fine = CorotationalPlant.build(body, mech, h, substeps=20, equilibrium=eq, load=load,
                                           force_basis=basis, W=design.reduced.W)
            rf = run_scenario(sc, design, fine, limits, s_star=shaped[sc.name].s_star)
            line += f", against 20 nonlinear substeps {1e3 * np.abs(res.y_t[:, :3] - rf.y_t[:, :3]).max():.4f} mm"
        print(line, flush=True)

    # 3. bound's trajectories ---------------------------------------------------------------
    if args.bound:
        from softtrack_cli.bound.sampling import TensionBox, workspace_inputs
        from softtrack_cli.simulate.nonlinear_plant import CorotationalStepper

        b = config.bound
        box = TensionBox(mech.tension_min, mech.tension_max, mech.pretension)
        exc = workspace_inputs(box, h, b.duration, corners=b.corners, max_corners=b.max_corners,
                               n_random=b.n_random, hold_time=b.hold_time, n_chirp=b.n_chirp,
                               f_min=b.f_min, f_max=b.f_max, seed=b.seed)
        U = exc.inputs
        T, _, K = U.shape
        cols = np.arange(min(args.bound, K))
        periods = min(args.bound_periods, T)
        stepper = CorotationalStepper(body, mech.M, (mech.rayleigh_mass, mech.rayleigh_stiffness), mech.pretension,
                                      h, substeps=substeps, equilibrium=eq)
        state = stepper.rest_state(cols.size)
        t0, c0 = time.perf_counter(), time.process_time()
        reach = np.zeros(cols.size)
        for t in range(periods):
            state = stepper.step(state, U[t][:, cols])
            reach = np.maximum(reach, np.linalg.norm((body.marker_rows @ (state.u - eq.u[:, None]))[:3], axis=0))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        s = stepper.stats
        per = cpu / (periods * cols.size)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"bound: {cols.size} of {K} trajectories × {periods} periods in {cpu:.1f} s of CPU (wall {wall:.1f} s) = "
              f"{1e3 * per:.1f} ms per "
              f"trajectory-period; {s.iterations / s.substeps:.2f} solves/substep, {s.refactorisations} "
              f"refactorisations, {s.subdivisions} subdivisions, at most {s.max_inverted} inverted elements; tip reach "
              f"up to {1e3 * reach.max():.1f} mm; peak memory {rss:.0f} MB")
        print(f"bound extrapolated: {K} × {T} trajectory-periods = {K * T * per:.0f} s on one core, "
              f"{K * T * per / 2:.0f} s on two worker processes")


if __name__ == "__main__":
    main()
