"""Stages ``synth-observer`` and ``synth-controller``: the LMI designs (method.md §5, §6).

Both solve their LMI, re-check it in float64 from the returned matrices (eigenvalues and a
rigorous Cholesky test), and refuse anything but a clean, verified optimum.
``synth-controller`` also writes ``gains.yaml``: every gain at full precision, in JSON
syntax (a subset of YAML), so that it diffs line by line in git and loads in two lines from
Python (``yaml.safe_load``/``json.load``) or MATLAB (``jsondecode(fileread(...))``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..artifacts import write_text_atomic
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, register
from .design_choice import effective_section, uses_tune
from .parameters import parameter_keys


def _check_payload(check) -> dict[str, Any]:
    """An LMICheck as plain numbers (what was verified, with what margin)."""
    out: dict[str, Any] = {"passed": bool(check.passed), "assembly_error_bound": float(check.assembly_error_bound)}
    for name in ("eigenvalue", "rump"):
        sub = getattr(check, name, None)
        if sub is None:
            continue
        out[name] = {
            "passed": bool(sub.passed),
            "margin_required": float(sub.margin_required),
            "margin_proved": float(sub.margin_proved) if sub.margin_proved is not None else float("nan"),
            "lambda_max": float(sub.lambda_max),
        }
    return out


# --------------------------------------------------------------------------------------
# synth-observer
# --------------------------------------------------------------------------------------


def compute_observer(ctx: StageContext) -> StageOutput:
    from ..codecs.design import observer_gains_to_payload
    from ..codecs.reduced import reduced_from_payload
    from ..lmi.scaling import design_observer_physical
    from ..tune.evaluate import ObserverGains

    cfg = effective_section(ctx.config, "observer", ctx.inputs.get("tune"))
    reduced = reduced_from_payload(ctx.inputs["reduce"])
    with ctx.reporter.progress("synth-observer") as progress, parameter_keys({"solver": "observer -> solver"}):
        result = design_observer_physical(
            reduced,
            q_d=cfg.disturbance_order,
            alpha_o=None if cfg.decay_rate == "search" else float(cfg.decay_rate),
            alpha_backoff=cfg.search_backoff,
            kappa=cfg.gain_bound,
            gain_weight=cfg.gain_tie_break,
            margin=cfg.margin,
            dc_gain_rcond_tol=cfg.dc_gain_rcond_tol,
            solver=cfg.solver,
            progress=progress,
        )
    design, K_o, C_o, physical_check = result.design, result.K_o, result.C_o, result.check
    scaling, rho_phys = result.scaling, result.spectral_radius
    gains = ObserverGains(A_o=design.A_o, B_o=design.B_o, C_o=C_o, K_o=K_o, q_d=int(design.q_d),
                          alpha_o=float(design.alpha_o), gamma_o=float(design.gamma_o), spectral_radius=rho_phys)
    payload = {
        **observer_gains_to_payload(gains), "P_o": design.P_o, "output_scale": scaling.measured, "E": design.E,
        "alpha_o_max": float(design.alpha_o_max) if design.alpha_o_max is not None else float("nan"),
        "spectral_radius": float(design.spectral_radius), "kappa": float(design.kappa),
        "gain_weight": float(design.gain_weight), "margin": float(design.margin),
        "gain_norm": float(design.gain_norm), "d_basis": design.d_basis,
        "P_o_design": design.P_o_design, "K_o_design": design.K_o_design,
        "checks": {"lmi_design_coordinates": _check_payload(design.lmi_check),
                   "gain_design_coordinates": _check_payload(design.gain_check),
                   "lmi_scaled": _check_payload(design.lmi_check_model),
                   "lmi_physical": _check_payload(physical_check)},
        "solver": design.solver, "status": design.status,
        "n_solves": int(design.n_solves),
    }

    solve_time = float(design.solve_time_s)

    def summary(reporter) -> None:
        bound = np.sqrt(1 - design.alpha_o)
        reporter.info(
            f"synth-observer: LMI (29), {design.A_o.shape[0]} observer states, q_d = {design.q_d}, "
            f"{design.n_solves} solve(s) with {design.solver} in {design.solve_time_s:.2f} s"
            + (f"; α_o, q_d, κ from the design search ({ctx.inputs['tune'].path.name})" if "tune" in ctx.inputs else "")
        )
        reporter.table(
            "observer (29)",
            ["α_o", "γ_o", "ρ(A_o − K_o C_o)", "√(1 − α_o)", "‖K_o‖ (physical)", "(29) re-check", "gain bound re-check"],
            [[f"{design.alpha_o:.4g}", f"{design.gamma_o:.4g}", f"{rho_phys:.5f}", f"{bound:.5f}",
              f"{np.linalg.norm(K_o, 2):.4g}", _verdict(physical_check), _verdict(design.gain_check)]],
        )

    return StageOutput(payload=payload, summary=summary, timings={"solve_s": solve_time})


def _verdict(check) -> str:
    rump = getattr(check, "rump", None)
    eig = getattr(check, "eigenvalue", None)
    parts = []
    if eig is not None:
        parts.append(f"λmax {eig.lambda_max:.2e}")
    if rump is not None:
        parts.append("Rump " + ("proved" if rump.passed else "FAILED"))
    return ", ".join(parts) or ("passed" if check.passed else "FAILED")


# --------------------------------------------------------------------------------------
# synth-controller
# --------------------------------------------------------------------------------------


def compute_controller(ctx: StageContext) -> StageOutput:
    from ..codecs.design import controller_gains_to_payload
    from ..codecs.reduced import reduced_from_payload
    from ..lmi.scaling import design_controller_physical
    from ..tune.evaluate import ControllerGains

    cfg = effective_section(ctx.config, "controller", ctx.inputs.get("tune"))
    reduced = reduced_from_payload(ctx.inputs["reduce"])
    q_d = int(ctx.inputs["synth-observer"].read("q_d"))
    with ctx.reporter.progress("synth-controller") as progress, parameter_keys({"solver": "controller -> solver"}):
        result = design_controller_physical(
            reduced,
            reference=cfg.reference,
            chain=cfg.chain,
            pole_choice=cfg.pole_choice,
            pole_factor=cfg.reference_pole_factor,
            alpha_c=cfg.decay_rate,
            kappa_c=cfg.gain_bound,
            rho_u=cfg.effort_penalty,
            uncertainty=cfg.uncertainty,
            weights=dict(cfg.objective_weights),
            structure=cfg.structure,
            feedforward=cfg.feedforward,
            condition_bound=cfg.condition_bound,
            q_d=q_d,
            margin=cfg.margin,
            solver=cfg.solver,
            progress=progress,
        )
    design, reference, L_i, K_c = result.design, result.reference, result.L_i, result.K_c
    feedforward, rho_phys, S_t = result.feedforward, result.spectral_radius, result.scaling.tracked
    gains = ControllerGains(A_s=reference.A_s, B_s=reference.B_s, C_s=reference.C_s, kind=reference.kind,
                            L=design.L, L_star=design.L_star, L_i=L_i, feedforward=feedforward,
                            alpha_c=float(design.alpha_c), spectral_radius=rho_phys)
    payload = {
        **controller_gains_to_payload(gains), "K_c": K_c, "X_t_scaled": design.X_t, "output_scale": S_t,
        "beta_t": float(design.beta_t), "gamma_t": float(design.gamma_t), "omega_t": float(design.omega_t),
        "mu": float(design.mu), "kappa_c": float(design.kappa_c),
        "rho_u": float(design.rho_u), "u_basis": design.u_basis, "spectral_radius": float(design.spectral_radius),
        "structure": design.structure, "uncertainty": design.uncertainty,
        "weights": {k: float(v) for k, v in design.weights.items()},
        "margin": float(design.margin), "integral_rcond": float(design.integral_rcond),
        "checks": {"lmi": _check_payload(design.lmi_check), "gain": _check_payload(design.gain_check)},
        "solver": design.solver, "status": design.status,
    }
    observer = ctx.inputs["synth-observer"]

    def write_gains() -> Path:
        path = ctx.out_dir / "gains.yaml"
        gains = {
            "_about": "softtrack gains; JSON syntax (valid YAML). u = -L_star x_ref - L xhat - dhat - L_i x_i"
                      + (" + s_star (model-following: L_star = -L, the feedforward s_star shaped from the "
                         "wanted trajectory, docs/method.md §6b)" if reference.follows_model else ""),
            "tool_version": __version__,
            "reduced_order": int(reduced.r),
            "h": float(reduced.h),
            "observer": {"K_o": observer.read("K_o").tolist(), "q_d": q_d,
                         "alpha_o": float(observer.read("alpha_o")), "gamma_o": float(observer.read("gamma_o"))},
            "controller": {"L": design.L.tolist(), "L_star": design.L_star.tolist(), "L_i": L_i.tolist(),
                           "alpha_c": float(design.alpha_c), "feedforward": None if feedforward is None else feedforward.tolist()},
            "reference_model": {"kind": reference.kind, "A_s": reference.A_s.tolist(),
                                "B_s": reference.B_s.tolist(), "C_s": reference.C_s.tolist()},
            "provenance": {"reduce": ctx.inputs["reduce"].content_hash, "synth-observer": observer.content_hash},
        }
        write_text_atomic(path, json.dumps(gains, indent=1, sort_keys=True) + "\n")
        return path

    def summary(reporter) -> None:
        solves = design.info.get("solves", [])
        fallbacks = [f for rec in solves for f in rec.get("fallbacks", [])]
        reporter.info(
            f"synth-controller: LMI (33'), structure {design.structure}, reference {reference.kind}, "
            f"{design.info.get('lmi_rows')} rows, {design.info.get('n_variables')} scalar variables; "
            f"{len(solves)} solve(s) with {design.solver} in {design.solve_time_s:.2f} s"
            + (f" (after {', '.join(fallbacks)})" if fallbacks else "")
            + (f"; α_c, κ_c, ρ_u, x̄ from the design search ({ctx.inputs['tune'].path.name})" if "tune" in ctx.inputs
               else "")
        )
        reporter.table(
            "controller (33'), ISS coefficients in output-scaled units",
            ["α_c", "β_t", "γ_t", "ω_t", "μ = 1/α_t", "ρ(A_c − B̄K_c)", "√(1 − α_c)", "LMI re-check", "gain re-check"],
            [[f"{design.alpha_c:.4g}", f"{design.beta_t:.4g}", f"{design.gamma_t:.4g}", f"{design.omega_t:.4g}",
              f"{design.mu:.4g}", f"{rho_phys:.5f}", f"{np.sqrt(1 - design.alpha_c):.5f}",
              _verdict(design.lmi_check), _verdict(design.gain_check)]],
        )

    return StageOutput(payload=payload, summary=summary, side_files=[write_gains],
                       timings={"solve_s": float(design.solve_time_s)})


def _tuned(config) -> tuple[str, ...]:
    """``("tune",)`` when the design's free choices come from the search (stages/design_choice.py)."""
    return ("tune",) if uses_tune(config) else ()


register(
    Stage(
        name="synth-observer",
        help=STAGE_HELP["synth-observer"],
        sections=lambda config: ("observer",),
        upstream=lambda config: ("reduce",) + _tuned(config),
        input_files=lambda config, base: [],
        compute=compute_observer,
    )
)
register(
    Stage(
        name="synth-controller",
        help=STAGE_HELP["synth-controller"],
        sections=lambda config: ("controller",),
        upstream=lambda config: ("reduce", "synth-observer") + _tuned(config),
        input_files=lambda config, base: [],
        compute=compute_controller,
    )
)
