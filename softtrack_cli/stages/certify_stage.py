"""Stage ``certify``: the invariant-manifold certificate, checked twice (method.md §7, §9).

1. The ISS certificate (35) with the manifold (41), in the tight and the paper's
   normalisation, re-proved from the stored matrices (Rump's Cholesky test).
2. The spectral radius of the full-order closed loop, on the backward-Euler design model and
   on the accurate sampled-data plant (the robot), by ARPACK on a sparse operator.

"Certified for the robot" needs the manifold inside the workspace level ``c`` measured on the
accurate plant, and both full-order radii below 1 (and, with ``material.uncertainty``, the
robot's radius below 1 at every vertex of the material box: method.md §4b). Anything less is reported plainly and the
stage exits with code 1, after writing ``certificate.h5`` and ``certificate.yaml``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..config import PipelineConfig
from ..errors import InputError
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register
from .parameters import parameter_keys


def _trajectory_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    from .scenario_setup import trajectory_files

    return trajectory_files(config, base_dir)


def _upstream(config: PipelineConfig) -> tuple[str, ...]:
    return ("assemble", "reduce", "bound", "synth-observer", "synth-controller")


def compute(ctx: StageContext) -> StageOutput:
    from ..codecs.design import loop_from_artifacts
    from ..codecs.model import sampled_from_artifact
    from ..lmi.certificate import certify_iss
    from ..lmi.fullorder import full_order_spectral_radius
    from ..simulate.closed_loop import ActuatorLimits
    from ..model.plant import AccuratePlant
    from ..simulate.scenarios import static_gain
    from .scenario_setup import reference_coverage, shaped_scenarios

    cfg, plant_cfg = ctx.config.certify, ctx.config.plant
    sampled = sampled_from_artifact(ctx.inputs["assemble"])
    mech, h = sampled.mech, sampled.h
    bound = ctx.inputs["bound"]
    design = loop_from_artifacts(ctx.inputs["reduce"], ctx.inputs["synth-observer"], ctx.inputs["synth-controller"])
    eta = float(bound.read("eta"))
    c = float(bound.read("workspace_level"))
    eta_plant = str(bound.read("plant"))
    uncertainty = str(ctx.inputs["synth-controller"].read("uncertainty"))
    limits = ActuatorLimits.from_mechanical(mech)
    # what the certificate covers: the shaped references of the config's scenarios
    coverage_scenarios = shaped_scenarios(ctx.config, ctx.base_dir, mech, design, limits, static_gain(mech))
    coverage = reference_coverage(coverage_scenarios)
    s_bar = cfg.s_bar if cfg.s_bar is not None else coverage["s_bar"]
    x_star = None
    if design.follows_model:
        x_star = coverage["x_star_bound"]
        if cfg.s_bar is not None:     # any reference with ‖s*‖ ≤ s̄: ‖x_r*‖ ≤ s̄ Σ_j ‖A_r^j B_r‖
            from ..lmi.closed_loop import reference_state_gain

            x_star = float(cfg.s_bar) * reference_state_gain(design)
    keys = {"solver": "certify -> solver", "substeps": "plant -> substeps", "rho_inf": "plant -> rho_inf"}
    with ctx.reporter.progress("certify") as progress, parameter_keys(keys):
        progress("ISS certificate (35)", 0.05)
        iss = certify_iss(
            design, eta, s_bar, workspace_level=c, alpha=cfg.alpha, alpha_tol=cfg.alpha_tol,
            normalisation=cfg.normalisation, variant=cfg.variant, uncertainty=uncertainty,
            solver=cfg.solver, margin=cfg.margin, with_l1=cfg.with_l1, reference_state_bound=x_star,
        )
        progress("full-order loop, design model", 0.5)
        design_plant = sampled.design_system()
        rho_design = full_order_spectral_radius(design, design_plant, mech.C_m, mech.C_t, k=cfg.arpack_k, tol=cfg.arpack_tol)
        progress("full-order loop, the robot's exact sampled plant", 0.7)
        rho_robot, robot_method = _robot_radius(design, mech, h, cfg, plant_cfg)
        checks = []
        if cfg.other_models:
            from ..simulate.robustness import check_on_model, match_names
            from .other_models import other_models

            shaped = coverage_scenarios
            names = {"cables": tuple(mech.cable_names), "measured": tuple(mech.measured_names),
                     "tracked": tuple(mech.tracked_names)}
            for j, om in enumerate(other_models(ctx.config, ctx.base_dir, ctx.out_dir, ctx.reporter)):
                progress(f"other model {om['name']}", 0.8 + 0.15 * j / len(cfg.other_models))
                other, other_h = om["sampled"].mech, om["sampled"].h
                try:
                    match_names(names, {"cables": tuple(other.cable_names), "measured": tuple(other.measured_names),
                                        "tracked": tuple(other.tracked_names)}, om["name"])
                    if abs(other_h - h) > 1e-12 * h:
                        raise InputError(f"model {om['name']!r} was assembled at h = {other_h} s, the design at {h} s")
                except InputError as exc:
                    raise config_error(f"certify -> other_models -> [{j}]", str(exc)) from None
                chk = check_on_model(design, other, h, shaped, limits, name=om["name"],
                                     method=cfg.spectral_method, substeps=plant_cfg.substeps, rho_inf=plant_cfg.rho_inf)
                checks.append((om, chk))
        box_checks = _box_radii(ctx, design, mech, lambda msg: progress(msg, 0.96))
    box, box_decision = _box_verdict(ctx.config, box_checks)
    decision, covers = _decide(iss, rho_design, rho_robot, eta_plant, c, checks, box, box_decision)
    ver = iss.verification

    def check(c_) -> dict[str, Any]:
        if c_ is None:
            return {"passed": False}
        return {"passed": bool(c_.passed), "eigenvalue_lambda_max": float(c_.eigenvalue.lambda_max),
                "eigenvalue_passed": bool(c_.eigenvalue.passed), "rump_passed": bool(c_.rump.passed),
                "margin_required": float(c_.rump.margin_required)}

    record: dict[str, Any] = {
        "verdict": decision.level,
        "certified_for_robot": bool(decision.certified_for_robot),
        "certified_for_nonlinear_robot": bool(covers.nonlinear_robot),
        "statement": covers.statement,
        "reasons": list(decision.reasons),
        "iss": {
            "feasible": bool(iss.feasible), "proved": bool(iss.proved), "certified": bool(iss.certified),
            "reason": iss.reason, "variant": iss.variant, "normalisation": iss.normalisation, "solver": iss.solver,
            "alpha": float(iss.alpha), "gamma": float(iss.gamma), "omega": float(iss.omega),
            "alpha_max": float(iss.alpha_max), "eta": eta, "s_bar": float(s_bar),
            "radius_sq": float(iss.radius_sq), "radius_sq_tight": float(iss.radius_sq_tight),
            "radius_sq_paper": float(iss.radius_sq_paper),
            "workspace_level_c": c,
            "percent_of_workspace": None if iss.percent_of_workspace is None else float(iss.percent_of_workspace),
            "paper_percent_of_workspace": float(100 * iss.radius_sq_paper / c) if c > 0 else None,
            "proof": ver.proof if ver is not None else "none",
            "proof_form": iss.info.get("proof_form"),
            "checks": {"lmi35": check(ver.lmi if ver else None), "normalisation": check((ver.tight if iss.normalisation == "tight" else ver.paper) if ver else None),
                       "lmi35_dual": check(ver.dual_lmi if ver else None)},
            "l1_radius_sq_from_rest": None if iss.l1 is None else float(iss.l1.radius_sq),
            "covers": ("(35) on the error loop (e_t, x_i, e_o): any initial error, every ‖ε‖ ≤ η; the manifold "
                       "adds ‖x_r*‖ ≤ X̄* of the references covered; ℓ1 bound: a start at rest only"
                       if design.follows_model else
                       "(35): any initial state, every ‖ε‖ ≤ η and ‖s*‖ ≤ s̄; ℓ1 bound: a start at rest only"),
            "reference": {"law": design.reference_kind, "s_bar": float(s_bar),
                          "s_bar_set_by": coverage["s_bar_set_by"] if cfg.s_bar is None else "certify.s_bar",
                          "x_star_bound": None if x_star is None else float(x_star),
                          "x_star_set_by": (coverage["x_star_set_by"] if cfg.s_bar is None else "certify.s_bar")
                          if x_star is not None else None,
                          "error_radius_sq": iss.info.get("error_radius_sq"),
                          "covered": coverage["covered"], "not_covered": coverage["not_covered"]},
        },
        "full_order": {
            name: {"spectral_radius": float(sc.spectral_radius), "plant_share": float(sc.plant_share),
                   "controller_share": float(sc.controller_share), "states": int(sc.n_states),
                   "residual": float(sc.residual), "verified": bool(sc.verified), "method": method}
            for name, sc, method in (("design_model", rho_design, "arpack"), ("accurate_plant", rho_robot, robot_method))
        },
        "other_models": {
            om["name"]: {"source": om["source"], "content_hash": om["content_hash"], "dofs": chk.n_dofs,
                         "frequencies_hz": [float(f) for f in chk.frequencies_hz],
                         "spectral_radius": chk.spectral_radius, "stable": chk.stable, "method": chk.method,
                         "scenarios": chk.scenarios}
            for om, chk in checks
        },
        **({"material_box": _box_record(box, box_decision, box_checks, bound)} if box is not None else {}),
        "eta_measured_on": eta_plant,
        "output_error_tracked_rel": float(bound.read("output_error/tracked_rel")),
        "output_error_measured_rel": float(bound.read("output_error/measured_rel")),
        "provenance": {name: art.content_hash for name, art in sorted(ctx.inputs.items())},
        "tool_version": __version__,
    }
    payload = {"record_yaml": _yaml(record), "P": _matrix(iss, "P"),
               "Q": _matrix(iss, "Q"), "certified_for_robot": bool(decision.certified_for_robot),
               "verdict": decision.level}

    def write_yaml() -> Path:
        from ..artifacts import write_text_atomic

        path = ctx.out_dir / "certificate.yaml"
        write_text_atomic(path, _yaml(record))
        return path

    def plot() -> Path:
        from ..plots import plot_manifold

        sampled = float(bound.read("max_reduced_state_norm")) ** 2
        return plot_manifold(ctx.out_dir / "certify_manifold.png", {
            "largest ‖x_r‖² sampled": sampled,
            "manifold (41), tight": float(iss.radius_sq_tight),
            "ℓ1 bound, from rest": record["iss"]["l1_radius_sq_from_rest"],
            "manifold (41), paper's λ_min": float(iss.radius_sq_paper),
        }, c)

    def summary(reporter) -> None:
        pct = record["iss"]["percent_of_workspace"]
        reporter.table(
            "ISS certificate (35), manifold (41)",
            ["α", "γ", "ω", "η", "s̄", "radius² tight", "radius² paper", "c", "tight / c"],
            [[f"{iss.alpha:.4g}", f"{iss.gamma:.4g}", f"{iss.omega:.4g}", f"{eta:.4g}", f"{s_bar:.4g}",
              f"{iss.radius_sq_tight:.4g}", f"{iss.radius_sq_paper:.4g}", f"{c:.4g}",
              "—" if pct is None else f"{pct:.3g} %"]],
        )
        reporter.info(f"certify: (35) {'proved' if iss.proved else 'NOT proved'} by {record['iss']['proof']}; "
                      f"normalisation {iss.normalisation}; {iss.reason}")
        ref = record["iss"]["reference"]
        if design.follows_model:
            err = (ref["error_radius_sq"] or {}).get(iss.normalisation)
            reporter.info(
                f"certify: model-following loop: ‖e_t‖² ≤ {err:.4g} from (35) on the error loop; "
                f"‖x_r*‖ ≤ {ref['x_star_bound']:.4g} (set by {ref['x_star_set_by']}), so "
                f"‖x_r‖² ≤ {iss.radius_sq:.4g}; s̄ = {ref['s_bar']:.4g} N (set by {ref['s_bar_set_by']})"
                if err is not None else "certify: model-following loop: (35) not proved")
        else:
            reporter.info(f"certify: s̄ = {ref['s_bar']:.4g} (set by {ref['s_bar_set_by']})")
        if ref["not_covered"]:
            reporter.info(f"certify: not covered (they leave the tension limits by design): "
                          f"{', '.join(ref['not_covered'])}")
        reporter.table(
            "full-order closed loop",
            ["plant", "method", "states", "spectral radius", "plant share of the eigenvector"],
            [[n.replace("_", " "), {"modal": "exact ZOH, modal", "arpack": "ARPACK"}[v["method"]], v["states"],
              f"{v['spectral_radius']:.5f}", f"{100 * v['plant_share']:.1f} %"]
             for n, v in record["full_order"].items()],
        )
        if checks:
            rows = []
            for om, chk in checks:
                sc_ = chk.scenarios
                p2p = next((v for k, v in sc_.items() if v.get("settling_time") is not None), None)
                push = next((v for v in sc_.values() if v.get("push_recovery_time") is not None
                             or v.get("push_recovered") is False), None)
                sine = sc_.get("sinusoid")
                rows.append([om["name"], chk.n_dofs, f"{chk.frequencies_hz[0]:.3f}" if chk.frequencies_hz.size else "—",
                             f"{chk.spectral_radius:.5f}", "stable" if chk.stable else "UNSTABLE",
                             "—" if p2p is None else f"{p2p['settling_time']:.2f}",
                             "—" if push is None else ("not recovered" if not push["push_recovered"]
                                                       else f"{push['push_recovery_time']:.2f}"),
                             "—" if not sine or not sine.get("amplitude") else
                             f"{100 * sine['tip_rms_error'] / sine['amplitude']:.3g} %"])
            reporter.table("the design on other models of the robot",
                           ["model", "DOFs", "f₁ (Hz)", "spectral radius", "loop", "settling (s)",
                            "push recovered (s)", "sine RMS"], rows)
        if box is not None:
            _box_summary(reporter, record["material_box"])
        reporter.info(f"certify: output reconstruction error {100 * record['output_error_tracked_rel']:.3g} % (tracked) "
                      f"beside η (method.md §4); η measured on the {eta_plant} plant")
        reporter.info(f"certify: {covers.statement}")
        if not decision.certified_for_robot:
            for why in decision.reasons:
                reporter.info(f"  - {why}")

    failure = None if decision.certified_for_robot else (
        f"certify: not certified for the robot ({decision.level}): " + "; ".join(decision.reasons)
    )
    return StageOutput(payload=payload, summary=summary, side_files=[write_yaml, plot], failure=failure)




def _decide(iss, rho_design, rho_robot, eta_plant: str, c: float, checks, box=None, box_decision=None):
    """The verdict and what it covers (:mod:`softtrack_cli.lmi.coverage`): η from the nonlinear
    plant covers the robot as η from the accurate plant does, and the words say which; a vertex
    of the material box where the loop is unstable withdraws "certified for the robot"."""
    from ..lmi.certificate import verdict
    from ..lmi.coverage import ROBOT_ETA_PLANTS, coverage

    others = {om["name"]: chk.spectral_radius for om, chk in checks}
    decision = _with_box(verdict(iss, rho_design.spectral_radius, rho_robot.spectral_radius,
                                 eta_plant in ROBOT_ETA_PLANTS, others), box_decision)
    held = box.describe() if box is not None and box_decision is not None and box_decision.holds else None
    return decision, coverage(decision, eta_plant, c, rho_robot.spectral_radius, list(others), material_box=held)


def _box_radii(ctx: StageContext, design, mech, progress) -> list[tuple[dict, Any, str]]:
    """The loop's spectral radius on the robot's plant at every vertex of ``material.uncertainty``
    (none without it): each vertex's model, as stage ``bound`` built it, through :func:`_robot_radius`."""
    from .material_box import vertex_models

    out = []
    for vm in vertex_models(ctx.config, ctx.base_dir, ctx.out_dir, ctx.reporter, mech):
        progress(f"material box: vertex {vm['vertex'].name}")
        rho, method = _robot_radius(design, vm["sampled"].mech, vm["sampled"].h, ctx.config.certify, ctx.config.plant)
        out.append((vm, rho, method))
    return out


def _box_verdict(config: PipelineConfig, box_checks):
    """The box and its verdict from the vertices' radii (None, None without a box)."""
    from ..model.uncertainty import box_verdict
    from .material_box import material_box

    box = material_box(config)
    if box is None:
        return None, None
    return box, box_verdict(box, {vm["vertex"].name: float(rho.spectral_radius) for vm, rho, _ in box_checks})


def _with_box(decision, box_decision):
    """The certificate's verdict with the box's: a vertex where the loop is unstable withdraws
    "certified for the robot" as an unstable other model does, and is named with its ρ."""
    from dataclasses import replace

    if box_decision is None or box_decision.holds:
        return decision
    if decision.certified_for_robot:
        return replace(decision, level="design-model", certified_for_robot=False,
                       reasons=("certified on the design model only",) + box_decision.reasons)
    return replace(decision, reasons=tuple(decision.reasons) + box_decision.reasons)


def _box_record(box, box_decision, box_checks, bound) -> dict[str, Any]:
    measured = bound.read("material_box") if "material_box" in bound.keys() else {}
    measured = measured.get("vertices", {}) if isinstance(measured, dict) else {}
    return {
        "box": box.describe(),
        "eta_rests_on": str(bound.read("eta_rests_on")),
        "holds": bool(box_decision.holds),
        "worst_vertex": box_decision.worst.name,
        "worst_spectral_radius": float(box_decision.worst_radius),
        "failing": [{"vertex": v.name, "label": v.label, "spectral_radius": rho, "margin": 1.0 - rho}
                    for v, rho in box_decision.failing],
        "covers": "the box's vertices, sampled: not a proof over its interior (method.md §4b)",
        "vertices": {
            vm["vertex"].name: {
                "label": vm["vertex"].label,
                "factors": {p: vm["vertex"].factor(p) for p, _ in vm["vertex"].offsets},
                "spectral_radius": float(rho.spectral_radius), "margin": 1.0 - float(rho.spectral_radius),
                "method": method, "states": int(rho.n_states),
                "eta": _get(measured, vm["vertex"].name, "eta"),
                "content_hash": vm["content_hash"],
            }
            for vm, rho, method in box_checks
        },
    }


def _get(tree: dict, name: str, key: str):
    value = tree.get(name, {}).get(key) if isinstance(tree.get(name), dict) else None
    return None if value is None else float(value)


def _box_summary(reporter, box: dict[str, Any]) -> None:
    rows = [[name, v["label"], "—" if v["eta"] is None else f"{v['eta']:.4g}", f"{v['spectral_radius']:.5f}",
             f"{v['margin']:.3g}", "stable" if v["spectral_radius"] < 1 else "UNSTABLE"]
            for name, v in box["vertices"].items()]
    reporter.table(f"the design over the material box {box['box']} (η of the certificate: the largest)",
                   ["vertex", "material", "η", "spectral radius", "1 − ρ", "loop"], rows)


def _robot_radius(design, mech, h, cfg, plant_cfg):
    """The loop's spectral radius on the robot's plant: the exact modal plant when the damping
    is Rayleigh (every eigenvalue; ``certify.spectral_method: auto``), else ARPACK on the
    generalised-α plant. Returns the SpectralCheck and the method's name."""
    from ..errors import InputError
    from ..lmi.fullorder import full_order_spectral_radius, modal_spectral_radius
    from ..model.modal_plant import ModalPlant
    from ..model.plant import AccuratePlant

    if cfg.spectral_method in ("auto", "modal"):
        try:
            return modal_spectral_radius(design, ModalPlant.from_mechanical(mech, h)), "modal"
        except InputError:
            if cfg.spectral_method == "modal":
                raise
    robot = AccuratePlant.from_mechanical(mech, h, substeps=plant_cfg.substeps, rho_inf=plant_cfg.rho_inf)
    return full_order_spectral_radius(design, robot, mech.C_m, mech.C_t, k=cfg.arpack_k, tol=cfg.arpack_tol), "arpack"


def _matrix(iss, name: str) -> np.ndarray:
    value = getattr(iss, name, None)
    if value is None:
        value = iss.info.get(name) if isinstance(iss.info, dict) else None
    return np.asarray(value) if value is not None else np.zeros((0, 0))


def _yaml(record: dict) -> str:
    import yaml

    from ..codecs.plain import plain

    return yaml.safe_dump(plain(record), sort_keys=False, allow_unicode=True)


def outcome(artifact) -> str | None:
    """Why an up-to-date certificate is a failure (for a skipped run's exit code)."""
    if bool(artifact.read("certified_for_robot")):
        return None
    return f"certify: not certified for the robot ({artifact.read('verdict')}); see {artifact.path.with_suffix('.yaml').name}"


register(
    Stage(
        name="certify",
        help=STAGE_HELP["certify"],
        sections=lambda config: ("plant", "certify", "simulate", "material.uncertainty"),
        upstream=_upstream,
        input_files=lambda config, base: _trajectory_files(config, base),
        compute=compute,
        outcome=outcome,
    )
)
