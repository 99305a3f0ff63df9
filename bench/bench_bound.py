"""Benchmark of stage ``bound`` on the accurate plant (method.md §4, §8).

Default: the trunk (``softtrack_cli.mesh.trunk``) when it exists, otherwise a clamped
silicone beam of the trunk's size from ``softtrack_cli.mesh.box`` (about the same number of
DOFs); a modal/ZOH reduced model of order 16; 64 workspace trajectories of 250 steps
(target: under 20 s). Reports the time per control period against the time of one sparse
solve with the same number of right-hand sides, η, the workspace level and the tip
workspace.

    /work/venv/bin/python bench/bench_bound.py [--trajectories 64] [--steps 250]
        [--substeps 10] [--order 16] [--model auto|trunk|beam] [--check-substeps]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from softtrack_cli.bound.residual import modelling_error_bound, simulate_projected
from softtrack_cli.bound.sampling import TensionBox, workspace_inputs
from softtrack_cli.bound.workspace import tip_workspace
from softtrack_cli.fem.build import build_mechanical_model
from softtrack_cli.fem.modal import rayleigh_for_modes
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction.modal import modal_truncation
from softtrack_cli.model.plant import AccuratePlant
from softtrack_cli.threads import thread_limits

H = 0.04  # s
MATERIAL = dict(young_modulus=450e3, poisson_ratio=0.45, density=1070.0)
TENSIONS = dict(pretension=0.5, tension_min=0.0, tension_max=3.0)  # N per cable


def trunk_or_beam(kind: str):
    """(BodyMesh, body length in m, label)."""
    if kind in ("auto", "trunk"):
        try:
            from softtrack_cli.mesh import trunk  # noqa: F401

            for name in ("trunk_body", "trunk_mesh", "make_trunk", "build_trunk"):
                fn = getattr(trunk, name, None)
                if callable(fn):
                    mesh = fn()
                    length = float(np.ptp(mesh.nodes[:, 2]))
                    return mesh, length, f"trunk ({name})"
            if kind == "trunk":
                raise SystemExit("softtrack_cli.mesh.trunk has no known constructor")
        except ImportError:
            if kind == "trunk":
                raise
    from softtrack_cli.mesh.box import beam_body

    mesh = beam_body(length=0.18, width=0.02, height=0.02, cells=(30, 6, 6), n_cables=4, cable_points=10)
    return mesh, 0.18, "beam 18 cm × 2 cm × 2 cm (trunk not available yet)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trajectories", type=int, default=64)
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--substeps", type=int, default=10)
    ap.add_argument("--rho-inf", type=float, default=0.8)
    ap.add_argument("--order", type=int, default=16)
    ap.add_argument("--model", choices=("auto", "trunk", "beam"), default="auto")
    ap.add_argument("--check-substeps", action="store_true", help="also measure η with twice the substeps")
    args = ap.parse_args()

    t0 = time.perf_counter()
    mesh, length, label = trunk_or_beam(args.model)
    names = [f"tip.{a}" for a in "xyz"] + [c.name for c in mesh.cables]
    mech0 = build_mechanical_model(mesh, **MATERIAL, rayleigh_mass=0.0, rayleigh_stiffness=0.0, lumped_mass=False,
                                   measured=names, tracked=names[:3], **TENSIONS)
    a_M, a_K, _ = rayleigh_for_modes(mech0.K, mech0.M, 0.07)
    mech = build_mechanical_model(mesh, **MATERIAL, rayleigh_mass=a_M, rayleigh_stiffness=a_K, lumped_mass=False,
                                  measured=names, tracked=names[:3], **TENSIONS)
    t_model = time.perf_counter() - t0
    print(f"model: {label}: {len(mesh.nodes)} nodes, n = {mech.n} DOFs, 2n = {2 * mech.n} states, "
          f"m = {mech.m}; Rayleigh a_M = {a_M:.3g} 1/s, a_K = {a_K:.3g} s  [{t_model:.1f} s]")

    t0 = time.perf_counter()
    system = DiscreteSystem(DescriptorModel.from_mechanical(mech, H))
    reduced = modal_truncation(system, args.order, design="zoh", coordinates="as-is")
    print(f"reduced: modal/zoh r = {reduced.r} [{time.perf_counter() - t0:.1f} s]")

    t0 = time.perf_counter()
    plant = AccuratePlant.from_mechanical(mech, H, substeps=args.substeps, rho_inf=args.rho_inf)
    t_fact = time.perf_counter() - t0
    print(f"plant: generalised-α ρ∞ = {args.rho_inf}, {args.substeps} substeps, backend "
          f"{plant._S_factor.backend}: factorisation {t_fact:.2f} s")

    box = TensionBox(mech.tension_min, mech.tension_max, mech.pretension)
    n_corner = 2**mech.m if 2**mech.m <= args.trajectories else 0
    rest = args.trajectories - n_corner
    ex = workspace_inputs(box, H, args.steps * H, n_random=rest - rest // 3, hold_time=0.5, n_chirp=rest // 3,
                          corners=n_corner > 0, seed=0)
    k = ex.k
    print(f"sweep: {ex.info['corners']} corners + {ex.info['n_random']} random + {ex.info['n_chirp']} chirps "
          f"= {k} trajectories × {args.steps} steps")

    def solve_time(cols: int, reps: int = 5) -> float:
        rhs = np.random.default_rng(0).standard_normal((mech.n, cols))
        plant._S_factor.solve(rhs)
        t = time.perf_counter()
        for _ in range(reps):
            plant._S_factor.solve(rhs)
        return (time.perf_counter() - t) / reps

    t_solve_k, t_solve_m = solve_time(k), solve_time(mech.m)

    t0 = time.perf_counter()
    proj = simulate_projected(plant, ex.inputs, reduced, mech.C_m, mech.C_t)  # "auto": impulse from rest
    t_sim = time.perf_counter() - t0
    t_step = t_sim / args.steps
    print(f"simulate + project (impulse response, {mech.m} columns, then convolution): {t_sim:.2f} s "
          f"(target < 20 s); per control period {1e3 * t_step:.1f} ms = {t_step / t_solve_m:.1f} × one "
          f"{mech.m}-RHS solve ({1e3 * t_solve_m:.2f} ms; {args.substeps} solves per period)")

    # the direct path: k columns per solve; time a few periods and extrapolate
    few = min(10, args.steps)
    t0 = time.perf_counter()
    simulate_projected(plant, ex.inputs[:few], reduced, mech.C_m, mech.C_t, method="direct")
    t_direct = (time.perf_counter() - t0) / few
    print(f"direct simulation of all {k} trajectories: {1e3 * t_direct:.1f} ms per control period = "
          f"{t_direct / t_solve_k:.1f} × one {k}-RHS solve ({1e3 * t_solve_k:.2f} ms); "
          f"{args.steps} steps would take {t_direct * args.steps:.1f} s")

    t0 = time.perf_counter()
    bound = modelling_error_bound(proj, reduced)
    print(f"bound [{time.perf_counter() - t0:.2f} s]: η = {bound.eta:.4g} (at step {bound.eta_location[0]}, "
          f"trajectory {bound.eta_location[1]} = {ex.kinds[bound.eta_location[1]]}), max‖x‖ = "
          f"{bound.max_state_norm:.4g}, max‖x_r‖ = {bound.max_reduced_state_norm:.4g}, c = {bound.workspace_level:.4g}")
    print(f"  η / max‖x_r‖ = {bound.eta / bound.max_reduced_state_norm:.3e}; max‖ρ‖ = {bound.residual_max:.4g}; "
          f"σ(B_r) = {np.array2string(bound.b_singular_values, precision=3)}")
    print(f"  d_u max per cable {np.array2string(bound.d_u_max, precision=3)} N, "
          f"RMS {np.array2string(bound.d_u_rms, precision=3)} N; variation max "
          f"{np.array2string(bound.d_u_variation_max, precision=3)} N")
    print(f"  output error: measured {1e3 * bound.measured_error_abs:.3f} mm ({100 * bound.measured_error_rel:.2f} %), "
          f"tracked {1e3 * bound.tracked_error_abs:.3f} mm ({100 * bound.tracked_error_rel:.2f} %)")

    t0 = time.perf_counter()
    ws = tip_workspace(mech.K, mech.H, mech.C_m, mech.measured_names, ex.inputs, length,
                       trajectory_outputs=proj.measured, box=box)
    print(f"tip workspace [{time.perf_counter() - t0:.2f} s]: static radius {100 * ws.static_radius:.2f} cm "
          f"(corners {100 * (ws.corner_radius or 0):.2f} cm, {100 * ws.static_radius_fraction:.1f} % of "
          f"{100 * length:.0f} cm), along trajectories {100 * ws.trajectory_radius:.2f} cm; extent "
          f"{np.array2string(ws.extent_cm, precision=2)} cm")

    if args.check_substeps:
        plant2 = AccuratePlant.from_mechanical(mech, H, substeps=2 * args.substeps, rho_inf=args.rho_inf)
        b2 = modelling_error_bound(simulate_projected(plant2, ex.inputs, reduced, mech.C_m, mech.C_t), reduced)
        print(f"η with {2 * args.substeps} substeps: {b2.eta:.4g} (ratio {bound.eta / b2.eta:.2f}; "
              f"≈ 4 would mean η is dominated by the plant's integration error)")


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
