"""Benchmark of stages ``synth-observer`` and ``synth-controller`` by SDP solver (issue 5).

For the trunk (configs/trunk.yaml) at r = 6, 16 and 26, builds the reduced model through the
stages (``softtrack run --until reduce``, cached in ``--cache``), then for the observer LMI (29)
and the controller LMI (33'') (method.md §5, §6) prints

- the LMI sizes: rows of each PSD block, scalar decision variables;
- per solver: cvxpy's compile time, the solver's time, the total, the status; for the
  controller also the structured solver (softtrack_cli.lmi.structured: its set-up of G and h
  in place of a compile, CVXOPT's own time, the iterations);
- which solver "auto" picks (the structured solver for (33''), sdp.pick_solver for the
  observer), and the whole designs (checks, LMI, float64 + Rump re-checks) with "auto".

The LMIs are timed as they are (an LMI of a model the design refuses may end "infeasible";
its time is still the time of that size). Where the trunk cannot give a reduced model at an
order (IRKA refuses r = 26, balanced truncation of the trunk at r = 26 came out unstable), the
reason is printed and a mass chain of the same sizes stands in (m = 4 inputs, p_m = 7
measured, p_t = 4 tracked outputs; tests/chain_models.py). The decoupled reference model needs
r to be a multiple of p_t = 4: at r = 6 and 26 the "plant" reference model is used.

Targets (issue 5): r = 6 each stage < 5 s; r = 26 both stages < 60 s; r = 16 fast.

    PYTHONPATH=.:tests /work/venv/bin/python bench/bench_synth.py [--orders 6 16 26]
        [--solvers clarabel cvxopt structured scs] [--cache /tmp/softtrack_bench_synth] [--all]

Clarabel is skipped above ``--clarabel-max-rows`` (default 80) rows unless ``--all``: it
took 80–115 s per solve at 76 rows and grows with rows⁶. SCS is capped at 5000 iterations.
The whole designs run up to ``--design-max-rows`` (200). With ``--solvers structured`` the
run takes a minute or two; CVXOPT through cvxpy on the 116-row controller LMI at r = 26 alone
takes about 5 minutes.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from softtrack_cli.artifacts import open_artifact  # noqa: E402
from softtrack_cli.threads import thread_limits  # noqa: E402
from softtrack_cli.errors import SofttrackError  # noqa: E402
from softtrack_cli.lmi import controller as ctl  # noqa: E402
from softtrack_cli.lmi import controller_lmi as ctl_lmi  # noqa: E402
from softtrack_cli.lmi import observer as obs  # noqa: E402
from softtrack_cli.lmi import sdp  # noqa: E402
from softtrack_cli.lmi.reference import decoupled_reference, plant_reference  # noqa: E402
from softtrack_cli.lmi.scaling import output_scaling, scaled_model  # noqa: E402
from softtrack_cli.codecs.reduced import reduced_from_payload  # noqa: E402

METHOD = {6: "irka", 16: "irka", 26: "bt"}
SCS_BENCH_OPTIONS = {"max_iters": 5000}


def trunk_reduced(r: int, cache: Path):
    """The trunk's reduced model at order r through the stages, or (None, reason)."""
    cfg = yaml.safe_load((ROOT / "configs" / "trunk.yaml").read_text())
    method = METHOD.get(r, "irka")
    cfg["reduce"] = {"method": method, "order": r, "table_orders": [r],
                     "table_methods": [method]}
    out = cache / f"r{r}"
    out.mkdir(parents=True, exist_ok=True)
    shared = cache / "shared"
    for name in ("mesh.h5", "model.h5"):          # mesh and assemble do not depend on r
        if (shared / name).exists() and not (out / name).exists():
            shutil.copy2(shared / name, out / name)
    path = out / "trunk.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    run = subprocess.run([sys.executable, "-m", "softtrack_cli", "run", str(path), "--out",
                          str(out), "--until", "reduce", "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    shared.mkdir(exist_ok=True)
    for name in ("mesh.h5", "model.h5"):
        if (out / name).exists() and not (shared / name).exists():
            shutil.copy2(out / name, shared / name)
    if run.returncode != 0:
        msg = (run.stderr or run.stdout).strip().splitlines()
        return None, f"{method} r = {r}: " + (msg[-1] if msg else f"exit {run.returncode}")
    return reduced_from_payload(open_artifact(out / "reduced.h5", "reduce")), None


def chain_standin(r: int):
    from chain_models import mass_chain

    # ζ = 0.2: spectral radius 0.95 at r = 26 (the trunk's is 0.935 at r = 16), detectable
    return mass_chain(max(r // 2 + 2, 8), inputs=(1, 3, 5, 7), meas=(0, 1, 2, 3, 4, 5, 7),
                      track=(1, 3, 5, 7), r=r, zeta=0.2)


def observer_problem(model):
    """LMI (29) at α_o = 0.15 in the design coordinates, as design_observer builds it."""
    A_r, B_r, C_m = model.A, model.B, model.C_m
    r, m = B_r.shape
    Q, _ = np.linalg.qr(B_r)
    A_od, _, C_od = obs.extended_model(A_r, Q, C_m, 0)
    E = np.vstack([obs.orthonormal_complement(B_r), np.zeros((A_od.shape[0] - r, r - m))])
    prob, alpha, (P, Kt, *_rest) = obs._build_problem(A_od, C_od, E, obs.GAIN_BOUND,
                                                     obs.LMI_MARGIN, obs.GAIN_TIE_BREAK, False)
    alpha.value = obs.DECAY_RATE
    n_var = P.shape[0] * (P.shape[0] + 1) // 2 + Kt.size + 1
    return prob, n_var


def controller_problem(model, ref):
    import cvxpy as cp

    loop = ctl_lmi.loop_matrices(model.A, model.B, model.C_t, ref)
    delta = cp.Parameter(nonneg=True, value=ctl.LMI_MARGIN)
    mu0 = max(float(np.linalg.norm(loop.C_tilde, 2)) ** 2, 1.0)
    prob, *_ = ctl._full_problem(cp, loop, ctl_lmi.input_basis(model.B), ctl.DECAY_RATE,
                                 ctl.GAIN_BOUND, 0.0, dict(ctl.OBJECTIVE_WEIGHTS), delta, mu0)
    return prob, ctl._n_variables(loop, "full")


def psd_rows(prob) -> list[int]:
    import cvxpy as cp

    return [int(c.args[0].shape[0]) for c in prob.constraints if isinstance(c, cp.constraints.PSD)]


def time_solver(build, solver: str) -> str:
    prob, _ = build()                                  # a fresh problem: compile time included
    opts = SCS_BENCH_OPTIONS if solver == "scs" else None
    t0 = time.perf_counter()
    try:
        rep = sdp.solve(prob, solver, options=opts)
        status = rep.status
    except (sdp.InfeasibleLMIError, sdp.InaccurateSolveError) as exc:
        status = exc.status
    total = time.perf_counter() - t0
    comp = getattr(prob, "compilation_time", None)
    st = getattr(prob, "solver_stats", None)
    solve_t = getattr(st, "solve_time", None) if st is not None else None
    fmt = lambda v: f"{v:8.2f}" if isinstance(v, (int, float)) else "       –"  # noqa: E731
    return f"{solver:9s} compile {fmt(comp)} s  solver {fmt(solve_t)} s  total {total:8.2f} s  {status}"


def time_structured(model, ref) -> str:
    """(33'') through softtrack_cli.lmi.structured: set-up (G, h) and CVXOPT's own time."""
    loop = ctl_lmi.loop_matrices(model.A, model.B, model.C_t, ref)
    mu0 = max(float(np.linalg.norm(loop.C_tilde, 2)) ** 2, 1.0)
    t0 = time.perf_counter()
    try:
        _, rep = ctl._solve_structured(loop, ctl_lmi.input_basis(model.B), ctl.DECAY_RATE,
                                       ctl.GAIN_BOUND, 0.0, dict(ctl.OBJECTIVE_WEIGHTS),
                                       ctl.LMI_MARGIN, mu0, ctl.CONDITION_BOUND, None, "(33')")
        status, comp, solve_t, its = rep.status, rep.compile_time_s, rep.solver_time_s, rep.iterations
    except (sdp.InfeasibleLMIError, sdp.InaccurateSolveError) as exc:
        status, comp, solve_t, its = exc.status, None, None, None
    total = time.perf_counter() - t0
    fmt = lambda v: f"{v:8.2f}" if isinstance(v, (int, float)) else "       –"  # noqa: E731
    return (f"{'structured':9s} set-up  {fmt(comp)} s  solver {fmt(solve_t)} s  total {total:8.2f} s  "
            f"{status} ({its} iterations)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--orders", type=int, nargs="+", default=[6, 16, 26])
    ap.add_argument("--solvers", nargs="+", default=["clarabel", "cvxopt", "structured", "scs"])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/softtrack_bench_synth"))
    ap.add_argument("--clarabel-max-rows", type=int, default=80)
    ap.add_argument("--design-max-rows", type=int, default=200)
    ap.add_argument("--all", action="store_true",
                    help="run Clarabel and the whole designs at every size")
    args = ap.parse_args()

    for r in args.orders:
        print(f"\n=== trunk, r = {r} " + "=" * 60)
        red, why = trunk_reduced(r, args.cache)
        source = "trunk"
        if red is None:
            print(f"  reduced model refused ({why}); timing a mass chain of the same sizes")
            red, source = chain_standin(r), "chain stand-in"
        model = scaled_model(red, output_scaling(red))
        p_t = model.C_t.shape[0]
        if model.r % p_t == 0:
            ref, ref_kind = decoupled_reference(model), "decoupled"
        else:
            ref, ref_kind = plant_reference(model), "plant"
            print(f"  r = {model.r} is not a multiple of p_t = {p_t}: 'plant' reference model")
        for stage, build in (("synth-observer (29)", lambda: observer_problem(model)),
                             ("synth-controller (33'')", lambda: controller_problem(model, ref))):
            prob, n_var = build()
            rows = psd_rows(prob)
            picks = ("structured → " if stage.startswith("synth-controller") else "") + \
                " → ".join(sdp.pick_solver(max(rows)))
            print(f"  {stage} on the {source}: PSD blocks {rows} rows, {n_var} scalar variables; "
                  f"auto picks {picks}")
            for solver in args.solvers:
                if solver == "structured":
                    if stage.startswith("synth-controller"):
                        print("    " + time_structured(model, ref), flush=True)
                    continue
                if solver == "clarabel" and max(rows) > args.clarabel_max_rows and not args.all:
                    print(f"    {solver:9s} skipped (> {args.clarabel_max_rows} rows; --all)")
                    continue
                print("    " + time_solver(build, solver), flush=True)
        # the whole designs with "auto" (checks, LMI, re-checks); beyond --design-max-rows the
        # raw "auto"-picked timing above stands for it (one CVXOPT solve at r = 26 takes minutes)
        if max(psd_rows(controller_problem(model, ref)[0])) > args.design_max_rows and not args.all:
            print(f"  whole designs skipped (> {args.design_max_rows} rows; --all)")
            continue
        t0 = time.perf_counter()
        try:
            o = obs.design_observer(model, solver="auto")
            print(f"  design_observer(auto): {time.perf_counter() - t0:.2f} s, {o.solver}, "
                  f"verified {o.verified}")
        except SofttrackError as exc:
            print(f"  design_observer(auto) refused: {str(exc)[:120]}")
        t0 = time.perf_counter()
        try:
            c = ctl.design_controller(model, ref, solver="auto")
            print(f"  design_controller(auto, {ref_kind}): {time.perf_counter() - t0:.2f} s, "
                  f"{c.solver}, {len(c.info['solves'])} solve(s), verified {c.verified}")
        except SofttrackError as exc:
            print(f"  design_controller(auto) refused: {str(exc)[:120]}")


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
