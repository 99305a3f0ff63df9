"""Benchmark of stage ``certify`` on the default trunk (method.md §7–§9, issue 6).

Builds the default trunk (configs/trunk.yaml values: 7 measured outputs, square tracking of
the tip and the cable saddle), a reduced model (modal truncation or IRKA, ZOH design), η and
the workspace level c on the accurate plant (a short workspace sweep), the observer and
controller of stages synth-observer / synth-controller, then times what ``certify`` does:

- the ISS certificate (35)–(41) by the Stein reduction (α search, polish, rigorous
  re-check, ℓ1 bound) — and, with ``--sdp``, one SDP of (35) at the chosen α for comparison;
- the full-order spectral radius on the backward-Euler design model (2n states);
- the full-order spectral radius on the accurate sampled-data plant (3n states).

Target (issue 6): certify, including the full-order spectral radius, in under 20 s.

    PYTHONPATH=. /work/venv/bin/python bench/bench_certify.py [--order 16]
        [--reduction modal|irka] [--trajectories 16] [--steps 150] [--sdp clarabel]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.linalg as sla

from softtrack_cli.bound.residual import modelling_error_bound, simulate_projected
from softtrack_cli.bound.sampling import TensionBox, workspace_inputs
from softtrack_cli.errors import SofttrackError
from softtrack_cli.fem.build import assemble_structure, model_from_structure
from softtrack_cli.fem.modal import rayleigh_for_modes
from softtrack_cli.lmi.certificate import certify_iss, verdict
from softtrack_cli.lmi.controller import design_controller
from softtrack_cli.lmi.controller_lmi import loop_matrices
from softtrack_cli.lmi.fullorder import full_order_spectral_radius
from softtrack_cli.lmi.loop import LoopDesign, loop_design
from softtrack_cli.lmi.observer import design_observer, extended_model
from softtrack_cli.lmi.reference import decoupled_reference
from softtrack_cli.mesh.trunk import trunk_mesh
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction.modal import modal_truncation
from softtrack_cli.model.plant import AccuratePlant
from softtrack_cli.threads import thread_limits

H = 0.04
MEASURED = ["tip.x", "tip.y", "tip.z", "cable1", "cable2", "cable3", "cable4"]
TRACKED = ["tip.x", "tip.y", "tip.z", "saddle = cable1 - cable2 + cable3 - cable4"]


def dare_design(reduced, ref) -> LoopDesign:
    """A loop design without LMIs, for timing ``certify`` when the LMI designs fail: the
    observer gain of a steady-state Kalman filter on (12) and the tracking gain of an LQR on
    (21), both from discrete Riccati equations (certify does not care how gains were made)."""
    A_r, B_r = reduced.A, reduced.B
    A_o, B_o, C_o = extended_model(A_r, B_r, reduced.C_m, 0)
    n_o = A_o.shape[0]
    # weights tuned on the trunk (r = 16): observer ρ ≈ 0.98, controller ρ ≈ 0.94; the saddle
    # direction has a DC gain of 6e-4 m/N, so its integrator needs a large weight
    Ro = 1e-4 * np.eye(C_o.shape[0])
    Xo = sla.solve_discrete_are(A_o.T, C_o.T, np.eye(n_o), Ro)
    K_o = A_o @ Xo @ C_o.T @ np.linalg.inv(C_o @ Xo @ C_o.T + Ro)
    lm = loop_matrices(A_r, B_r, reduced.C_t, ref)
    nz, r = lm.A_c.shape[0], reduced.r
    Qc = 1e2 * lm.C_tilde.T @ lm.C_tilde + 1e-1 * np.eye(nz)
    Qc[2 * r:, 2 * r:] += 1e2 * np.eye(nz - 2 * r)
    Rc = 1e-2 * np.eye(B_r.shape[1])
    Xc = sla.solve_discrete_are(lm.A_c, lm.B_bar, Qc, Rc)
    Bb = lm.B_bar
    K_c = np.linalg.solve(Bb.T @ Xc @ Bb + Rc, Bb.T @ Xc @ lm.A_c)
    L = K_c[:, :r]
    return LoopDesign(reduced=reduced, A_o=A_o, B_o=B_o, C_o=C_o, K_o=K_o, q_d=0,
                      A_s=ref.A_s, B_s=ref.B_s, C_s=ref.C_s, L=L, L_star=K_c[:, r:2 * r] - L,
                      L_i=K_c[:, 2 * r:], feedforward=None, alpha_o=0.0, alpha_c=0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--order", type=int, default=16)
    ap.add_argument("--reduction", choices=("modal", "irka"), default="irka",
                    help="irka (default; modal truncation loses the saddle DC-gain direction)")
    ap.add_argument("--trajectories", type=int, default=16)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--sdp", default=None, help="also solve one SDP of (35) with this solver")
    ap.add_argument("--gains", choices=("auto", "lmi", "dare"), default="dare",
                    help="dare (default: the LMI designs failed on the trunk at r = 8-16 when "
                         "this bench was written), lmi, or auto (lmi, then dare)")
    ap.add_argument("--s-bar", type=float, default=0.0,
                    help="largest ‖s*‖ (m); 0 is the paper's (60)")
    args = ap.parse_args()

    t0 = time.perf_counter()
    mesh = trunk_mesh()
    st = assemble_structure(mesh, young_modulus=450e3, poisson_ratio=0.45, density=1070.0)
    a_m, a_k, _ = rayleigh_for_modes(st.K, st.M, 0.07)
    mech = model_from_structure(st, mesh, rayleigh_mass=a_m, rayleigh_stiffness=a_k,
                                measured=MEASURED, tracked=TRACKED, pretension=0.1,
                                tension_min=0.0, tension_max=1.5)
    system = DiscreteSystem(DescriptorModel.from_mechanical(mech, H))
    plant = AccuratePlant.from_mechanical(mech, H)
    print(f"trunk: n = {mech.n} DOFs, 2n = {2 * mech.n}, m = {mech.m}, p_m = {mech.C_m.shape[0]}, "
          f"p_t = {mech.C_t.shape[0]} [{time.perf_counter() - t0:.1f} s]")

    t0 = time.perf_counter()
    if args.reduction == "modal":
        reduced = modal_truncation(system, args.order, design="zoh")
    else:
        from softtrack_cli.reduction.irka import irka
        from softtrack_cli.reduction.projection import make_reduced_model
        res = irka(system, args.order)
        reduced = make_reduced_model(system, res.V, res.W, "irka", design="zoh")
        del res
    print(f"reduced: {args.reduction}/zoh r = {reduced.r} [{time.perf_counter() - t0:.1f} s]")

    t0 = time.perf_counter()
    box = TensionBox(mech.tension_min, mech.tension_max, mech.pretension)
    ex = workspace_inputs(box, H, args.steps * H, n_random=args.trajectories // 2, hold_time=0.5,
                          n_chirp=args.trajectories // 2, corners=True, seed=0)
    proj = simulate_projected(plant, ex.inputs, reduced, mech.C_m, mech.C_t)
    bound = modelling_error_bound(proj, reduced)
    eta, c = float(bound.eta), float(bound.workspace_level)
    print(f"bound (accurate plant, {ex.k} trajectories × {args.steps} steps): η = {eta:.4g}, "
          f"c = {c:.4g} [{time.perf_counter() - t0:.1f} s]")

    t0 = time.perf_counter()
    ref = decoupled_reference(reduced)
    design, how = None, "LMI designs (29), (33')" if args.gains != "dare" else "DARE gains"
    if args.gains in ("auto", "lmi"):
        try:
            obs = design_observer(reduced, alpha_o=None)
            ctl = design_controller(reduced, ref)
            design = loop_design(reduced, obs, ctl, ref)
        except SofttrackError as exc:
            if args.gains == "lmi":
                raise
            how = f"DARE gains (the LMI designs failed: {str(exc)[:90]}…)"
    if design is None:
        design = dare_design(reduced, ref)
    s_bar = args.s_bar
    print(f"designs: {how} [{time.perf_counter() - t0:.1f} s, not part of certify]")

    t_cert = time.perf_counter()
    t0 = time.perf_counter()
    cert = certify_iss(design, eta, s_bar, workspace_level=c)
    t_iss = time.perf_counter() - t0
    v = cert.verification
    print(f"ISS (35) by the Stein reduction: {t_iss:.2f} s, {cert.n_evaluations} α evaluations; "
          f"ρ(G) = {cert.spectral_radius_G:.5f}, α = {cert.alpha:.5f} of α_max = {cert.alpha_max:.5f}, "
          f"γ = {cert.gamma:.4g}, ω = {cert.omega:.4g}, LMI {v.lmi.eigenvalue.size} rows")
    used = v.dual_lmi if cert.info.get("proof_form") == "dual" else v.lmi
    print(f"  re-check: proof {v.proof}; λ_max (row-scaled) from P {v.lmi.eigenvalue.lambda_max:.3e}, "
          f"dual {v.dual_lmi.eigenvalue.lambda_max:.3e}; margin required {v.margin:.1e}, proved "
          f"{used.rump.margin_proved:.3e}; slack {cert.info.get('slack'):.0e}")
    pct = lambda x: 100.0 * x / c  # noqa: E731
    print(f"  manifold ‖x_r‖² ≤ tight {cert.radius_sq_tight:.4g} ({pct(cert.radius_sq_tight):.2f} % of c), "
          f"paper (same P) {cert.radius_sq_paper:.4g} ({pct(cert.radius_sq_paper):.2f} %), "
          f"paper optimised {cert.radius_sq_paper_optimised:.4g} "
          f"({pct(cert.radius_sq_paper_optimised):.2f} %)")
    if cert.l1 is not None:
        print(f"  ℓ1 bound (start at rest): ‖x_r‖² ≤ {cert.l1.radius_sq:.4g} "
              f"({pct(cert.l1.radius_sq):.2f} % of c; {cert.l1.terms} terms; ratio to tight "
              f"{cert.l1.radius_sq / cert.radius_sq_tight:.3f})")
    print(f"  verdict ISS: certified = {cert.certified} {cert.reason}")
    fixed = certify_iss(design, eta, s_bar, workspace_level=c, variant="fixed", with_l1=False)
    print(f"  toolbox variant (α = 0.05, ω = 1, γ = 7): proved {fixed.proved}, radius "
          f"{fixed.radius_sq:.4g} ({pct(fixed.radius_sq):.2f} % of c) {fixed.reason}")

    t0 = time.perf_counter()
    be = full_order_spectral_radius(design, system)
    print(f"full order, design model ({be.n_states} states): ρ = {be.spectral_radius:.6f} "
          f"(plant share {be.plant_share:.3f}, residual {be.residual:.1e}, {be.n_matvec} products) "
          f"[{time.perf_counter() - t0:.2f} s]")
    t_design = time.perf_counter() - t_cert
    t0 = time.perf_counter()
    acc = full_order_spectral_radius(design, plant, mech.C_m, mech.C_t)
    print(f"full order, accurate plant ({acc.n_states} states): ρ = {acc.spectral_radius:.6f} "
          f"(plant share {acc.plant_share:.3f}, residual {acc.residual:.1e}, {acc.n_matvec} products) "
          f"[{time.perf_counter() - t0:.2f} s]")
    print(f"  top eigenvalues (accurate): {np.array2string(acc.eigenvalues[:4], precision=4)}")
    t_total = time.perf_counter() - t_cert
    vd = verdict(cert, be.spectral_radius, acc.spectral_radius, True)
    print(f"verdict: {vd.level}; {'; '.join(vd.reasons)}")
    print(f"certify total: {t_total:.1f} s (ISS + design-model radius {t_design:.1f} s; target < 20 s)")

    if args.sdp:
        t0 = time.perf_counter()
        sd = certify_iss(design, eta, s_bar, workspace_level=c, alpha=cert.alpha, solver=args.sdp,
                         with_l1=False)
        print(f"one SDP of (35) with {args.sdp} at the same α: {time.perf_counter() - t0:.1f} s, "
              f"radius {sd.radius_sq:.4g} (Stein {cert.radius_sq:.4g}), proved {sd.proved}")


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
