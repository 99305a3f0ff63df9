"""Stage ``assemble``: FEM matrices and the sparse backward-Euler descriptor model (method.md §2)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..config import CombinationSpec, PipelineConfig
from ..fem.types import MechanicalModel
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register


def _sections(config: PipelineConfig) -> tuple[str, ...]:
    return ("material", "assemble")


def _upstream(config: PipelineConfig) -> tuple[str, ...]:
    return () if config.assemble.source == "files" else ("mesh",)


def _input_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    files = config.assemble.files
    if config.assemble.source != "files" or files is None:
        return []
    paths = [files.mass, files.stiffness, files.damping, files.cables, files.outputs, files.system_matrix]
    return [p if p.is_absolute() else base_dir / p for p in paths if p is not None]


def _output_specs(rows: list) -> list:
    from ..fem.outputs import OutputCombination

    specs = []
    for row in rows:
        if isinstance(row, CombinationSpec):
            specs.append(OutputCombination(name=row.name, terms=tuple(row.combination.items())))
        else:
            specs.append(row)
    return specs


def _damping(config: PipelineConfig, structure) -> tuple[float, float]:
    """Rayleigh coefficients from the config: explicit, or ζ at two frequencies or modes."""
    from ..fem.mass import rayleigh_coefficients
    from ..fem.modal import rayleigh_for_modes

    mat = config.material
    if mat.uses_coefficients:
        return float(mat.rayleigh_mass), float(mat.rayleigh_stiffness)
    if mat.damping_frequencies is not None:
        f1, f2 = mat.damping_frequencies
        return rayleigh_coefficients(mat.damping_ratio, f1, f2)
    a_m, a_k, _ = rayleigh_for_modes(structure.K, structure.M, mat.damping_ratio, tuple(mat.damping_modes))
    return a_m, a_k


def build_from_mesh(ctx: StageContext, progress) -> MechanicalModel:
    """The mechanical model from the ``mesh`` artifact and the config."""
    from ..fem.build import assemble_structure, model_from_structure
    from ..fem.mass import density_for_total_mass
    from ..fem.outputs import OutputSpecError, UnknownOutputError
    from ..codecs.mesh import body_from_payload

    config = ctx.config
    body = body_from_payload(ctx.inputs["mesh"])
    mat, asm = config.material, config.assemble
    density = mat.density if mat.total_mass is None else density_for_total_mass(body.nodes, body.tets, mat.total_mass)
    structure = assemble_structure(
        body,
        young_modulus=mat.young_modulus,
        poisson_ratio=mat.poisson_ratio,
        density=density,
        lumped_mass=asm.mass == "lumped",
        element=asm.element,
        progress=lambda msg, f: progress(msg, 0.6 * f),
    )
    progress("damping", 0.65)
    a_m, a_k = _damping(config, structure)
    act = asm.actuation
    try:
        mech = model_from_structure(
            structure,
            body,
            rayleigh_mass=a_m,
            rayleigh_stiffness=a_k,
            measured=_output_specs(asm.measured),
            tracked=_output_specs(asm.tracked),
            pretension=act.pretension,
            tension_min=act.tension_min,
            tension_max=act.tension_max,
        )
    except (UnknownOutputError, OutputSpecError) as exc:
        context = getattr(exc, "context", "") or "outputs"
        index = f"[{exc.index}]" if getattr(exc, "index", None) is not None else ""
        raise config_error(f"assemble -> {context}{index}", str(exc)) from None
    except ValueError as exc:
        raise config_error("assemble -> actuation", str(exc)) from None
    if asm.at_equilibrium:
        progress("equilibrium under the pretension and gravity", 0.7)
        mech = tangent_at_equilibrium(body, mech, config)
    return mech


def tangent_at_equilibrium(body, mech: MechanicalModel, config: PipelineConfig) -> MechanicalModel:
    """The linear model at the equilibrium under the pretension (or
    ``assemble.linearisation_tensions``) and gravity (method.md §10)."""
    from ..errors import NumericalError
    from ..fem.corotational import linearised_model, solve_equilibrium
    from .nonlinear_setup import nonlinear_body

    tension = mech.pretension
    given = config.assemble.linearisation_tensions
    if given is not None:
        if len(given) != mech.m:
            raise config_error("assemble -> linearisation_tensions",
                               f"{len(given)} tension(s) for {mech.m} cables ({', '.join(mech.cable_names)})")
        tension = np.asarray(given, dtype=float)
    nonlinear = nonlinear_body(config, body, mech)
    try:
        equilibrium = solve_equilibrium(nonlinear, tension)
    except NumericalError as exc:
        key = "linearisation_tensions" if given is not None else "linearisation"
        raise config_error(f"assemble -> {key}", f"no equilibrium to linearise at: {exc}") from None
    # the bent robot is another model of it: Rayleigh damping on its tangent, so that its exact
    # modal plant exists and a design is checked on it in milliseconds (method.md §10)
    return linearised_model(nonlinear, mech, equilibrium, damping="rotated" if given is None else "tangent")


def build_from_files(ctx: StageContext) -> MechanicalModel:
    """The mechanical model from user-supplied matrix files (bring your own model)."""
    from ..fem.byo import read_model_files
    from ..fem.outputs import OutputSpecError, UnknownOutputError

    files = ctx.config.assemble.files
    act = ctx.config.assemble.actuation
    mat = ctx.config.material
    damping: dict[str, Any]
    if mat.uses_coefficients:
        damping = {"rayleigh_mass": mat.rayleigh_mass, "rayleigh_stiffness": mat.rayleigh_stiffness}
    elif mat.damping_frequencies is not None:
        damping = {"damping_ratio": mat.damping_ratio, "damping_frequencies": tuple(mat.damping_frequencies)}
    else:
        damping = {"damping_ratio": mat.damping_ratio, "damping_modes": tuple(mat.damping_modes)}

    def path(p: Path | None) -> Path | None:
        return ctx.resolve(p) if p is not None else None

    try:
        return read_model_files(
            format=files.format,
            mass=path(files.mass),
            stiffness=path(files.stiffness),
            damping=path(files.damping),
            system_matrix=path(files.system_matrix),
            cables=path(files.cables),
            outputs=path(files.outputs),
            h=files.system_matrix_h if files.system_matrix_h is not None else ctx.config.assemble.h,
            output_names=files.output_names,
            cable_names=files.cable_names,
            measured=_output_specs(ctx.config.assemble.measured),
            tracked=_output_specs(ctx.config.assemble.tracked),
            pretension=act.pretension,
            tension_min=act.tension_min,
            tension_max=act.tension_max,
            **damping,
        )
    except (UnknownOutputError, OutputSpecError) as exc:
        index = f"[{exc.index}]" if getattr(exc, "index", None) is not None else ""
        raise config_error(f"assemble -> {getattr(exc, 'context', '') or 'outputs'}{index}", str(exc)) from None
    except ValueError as exc:
        raise config_error("assemble -> files", str(exc)) from None


def backward_euler_damping(freq_hz: np.ndarray, zeta: np.ndarray, h: float) -> np.ndarray:
    """Effective damping ratio of each mode under backward Euler at step ``h`` (method.md §8).

    A continuous pole ``s = −ζω + iω√(1−ζ²)`` maps to ``z = 1/(1 − h s)``; its effective
    continuous counterpart is ``ŝ = log(z)/h`` and the effective ratio ``−Re ŝ / |ŝ|``.
    """
    omega = 2 * np.pi * np.asarray(freq_hz)
    zeta = np.asarray(zeta)
    s = -zeta * omega + 1j * omega * np.sqrt(np.clip(1 - zeta**2, 0, None))
    s_hat = np.log(1.0 / (1.0 - h * s)) / h
    return -s_hat.real / np.abs(s_hat)


def completion_to_payload(completion) -> dict[str, Any]:
    """The ``completion`` group of ``model.h5`` (docs/artifacts.md)."""
    return {
        "names": list(completion.names),
        "coefficients": completion.coefficients,
        "cable_names": list(completion.cable_names),
        "internal_patterns": completion.internal_patterns,
        "compliance": completion.compliance,
        "dc_scale": completion.dc_scale,
        "tracked_singular_values": completion.tracked_singular_values,
        "condition_tracked": completion.condition_tracked,
        "condition_square": completion.condition_square,
        "orthogonality": completion.orthogonality,
        "reason": COMPLETION_REASON,
    }


#: Why the added rows are what they are, recorded with them (method.md §6).
COMPLETION_REASON = (
    "fewer tracked outputs than cables: each added row is a combination of the cable displacements whose DC gain "
    "from the tensions is one of an orthonormal basis of the tension patterns the tracked outputs do not see "
    "(the null space of C_t K^-1 H^T); tracked at 0, they leave the least-norm tensions that hold the tracked "
    "outputs, and the square DC gain is as well conditioned as the tracked rows alone"
)


def compute(ctx: StageContext) -> StageOutput:
    from ..codecs.model import sampled_to_payload
    from ..codecs.sampled import SampledModel
    from ..fem.completion import complete_model
    from ..fem.modal import natural_frequencies
    from .convergence_report import discretisation_error

    asm = ctx.config.assemble
    completion = None
    with ctx.reporter.progress("assemble") as progress:
        if asm.source == "files":
            mech = build_from_files(ctx)
        else:
            mech = build_from_mesh(ctx, progress)
        if asm.complete_tracking == "auto":
            progress("completing the tracking", 0.72)
            mech, completion = complete_model(mech)
        progress("descriptor model", 0.75)
        sampled = SampledModel(mech, asm.h, asm.scheme)
        descriptor = sampled.descriptor()
        progress("natural frequencies", 0.8)
        n_modes = min(asm.n_modes, mech.n - 2)
        modal = natural_frequencies(
            mech.K,
            mech.M,
            n_modes,
            rayleigh_mass=mech.rayleigh_mass,
            rayleigh_stiffness=mech.rayleigh_stiffness,
        )
    be_zeta = backward_euler_damping(modal.frequencies_hz, modal.damping_ratios, asm.h)
    payload = sampled_to_payload(sampled, mass_kind=asm.mass)
    payload["element"] = asm.element if asm.source == "mesh" else "files"
    error = (
        discretisation_error(ctx.config, ctx.out_dir, modal.frequencies_hz)
        if asm.source == "mesh"
        else {"available": 0, "why": "the model comes from matrix files (no mesh to refine)"}
    )
    payload["discretisation_error"] = error
    payload["modal"] = {
        "frequencies_hz": modal.frequencies_hz,
        "damping_ratios": modal.damping_ratios,
        "backward_euler_damping_ratios": be_zeta,
    }
    if completion is not None:
        payload["completion"] = completion_to_payload(completion)

    def summary(reporter) -> None:
        nnz = mech.K.nnz
        element = f"{asm.element} elements, " if asm.source == "mesh" else ""
        reporter.info(
            f"assemble: {element}n = {mech.n} DOFs ({2 * mech.n} states), m = {mech.m} cables, "
            f"{mech.C_m.shape[0]} measured and {mech.C_t.shape[0]} tracked outputs, nnz(K) = {nnz}, "
            f"nnz(S) = {descriptor.S().nnz}"
        )
        reporter.info(f"assemble: measured {', '.join(mech.measured_names)}; tracked {', '.join(mech.tracked_names)}")
        if completion is not None:
            k = len(completion.names)
            reporter.info(
                f"assemble: {mech.m} cables, {mech.C_t.shape[0] - k} tracked outputs: added {k} internal "
                f"combination{'s' if k > 1 else ''} of the cable displacements, tracked at 0 (assemble.complete_tracking):"
            )
            for line, c in zip(completion.describe(), completion.compliance):
                reporter.info(f"  {line}   (its tension pattern: {1e3 * c:.3g} mm/N of cable travel, none at the tracked outputs)")
            reporter.info(
                "  why: their DC gains span, orthonormally, the tension patterns the tracked outputs do not see, so at rest "
                "the tensions are the least-norm ones that hold the tracked outputs; square DC gain condition number "
                f"{completion.condition_square:.4g} (the tracked rows alone: {completion.condition_tracked:.4g}, the lowest possible)"
            )
        reporter.info(
            f"assemble: Rayleigh a_M = {mech.rayleigh_mass:.4g} 1/s, a_K = {mech.rayleigh_stiffness:.4g} s; "
            f"scheme {asm.scheme}, h = {asm.h} s"
        )
        warning = damping_shortfall(ctx.config.material, modal.frequencies_hz, modal.damping_ratios)
        if warning:
            reporter.warn(warning)
        reporter.table(
            "natural frequencies",
            ["mode", "f (Hz)", "ζ", f"ζ under backward Euler, h = {asm.h} s"],
            [
                [i + 1, f"{f:.3f}", f"{z:.4f}", f"{zb:.3f}"]
                for i, (f, z, zb) in enumerate(zip(modal.frequencies_hz, modal.damping_ratios, be_zeta))
            ],
        )

        if error["available"]:
            first = float(error["relative_error"][0])
            reporter.info(
                f"assemble: discretisation error of the first natural frequency {100 * first:+.2f} % "
                f"against the converged estimate {error['reference_hz'][0]:.4f} Hz ({error['reference_method']}, "
                "convergence.h5); modes 1-" + str(len(error["relative_error"])) + ": "
                + ", ".join(f"{100 * e:+.2f} %" for e in error["relative_error"])
            )
        else:
            reporter.info(f"assemble: discretisation error not known: {error['why']}")

    return StageOutput(payload=payload, summary=summary)


#: Relative shortfall of a mode's damping ratio below the asked ζ that is reported: Rayleigh
#: damping meets ζ exactly at its two modes (or frequencies) and gives less between them; a
#: tenth less is what a user would notice in a step response.
DAMPING_SHORTFALL_RTOL: float = 0.1


def damping_shortfall(mat: Any, frequencies_hz: np.ndarray, damping_ratios: np.ndarray) -> str | None:
    """A warning when a mode between the two where the damping ratio is met gets markedly
    less (:data:`DAMPING_SHORTFALL_RTOL`), with the achieved ratio of the modes between and
    around; None when the damping is given by coefficients or every mode between gets it."""
    if mat.uses_coefficients:
        return None
    f = np.asarray(frequencies_hz, dtype=float)
    z = np.asarray(damping_ratios, dtype=float)
    target = float(mat.damping_ratio)
    if mat.damping_frequencies is not None:
        lo, hi = (float(x) for x in mat.damping_frequencies)
        anchors = f"damping_frequencies {lo:g} and {hi:g} Hz"
    else:
        i, j = sorted(int(k) for k in mat.damping_modes)
        if j > f.size:
            return None
        lo, hi = f[i - 1], f[j - 1]
        anchors = f"damping_modes {i} and {j}"
    between = np.flatnonzero((f > lo * (1 + 1e-9)) & (f < hi * (1 - 1e-9)))
    short = [k for k in between if z[k] < (1 - DAMPING_SHORTFALL_RTOL) * target]
    if not short:
        return None
    shown = range(max(0, int(between[0]) - 1), min(f.size, int(between[-1]) + 2))
    modes = ", ".join(f"mode {k + 1} ({f[k]:.3g} Hz) {100 * z[k]:.2g} %" for k in shown)
    return (f"assemble: material.damping_ratio {100 * target:.3g} % is met at {anchors}, and Rayleigh damping is less "
            f"between them: {modes}; to meet it at mode {short[0] + 1} as well, put it among material.damping_modes "
            "(or give damping_frequencies around the band that matters)")


register(
    Stage(
        name="assemble",
        help=STAGE_HELP["assemble"],
        sections=_sections,
        upstream=_upstream,
        input_files=_input_files,
        compute=compute,
    )
)
