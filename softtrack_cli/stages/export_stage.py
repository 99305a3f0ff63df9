"""Stage ``export``: the controller bundle and the files that put the design on a robot.

Reads the design (``reduce``, ``synth-observer``, ``synth-controller``), the assembled model
(names, outputs, limits, the operating point) and the certificate (its verdict), and writes

- ``export.h5``, the artifact: the bundle's text and the verdict (what ``run --check`` and the
  staleness checks read);
- ``controller_bundle.json`` (:mod:`softtrack_cli.runtime`, docs/artifacts.md): every matrix
  and constant of the controller step, the signals' names, units and offsets;
- ``controller_references.json`` (``export.references``): the shaped ``s*`` of every
  scenario of the config, for the runtime's ``step_with_s_star``;
- the files of ``export.formats`` (``softtrack export CONFIG --format ...``): C, MATLAB, SOFA,
  ROS 2 (:mod:`softtrack_cli.export`).

A design that is not certified for the robot is refused for any format unless
``export.allow_uncertified`` (``--allow-uncertified``); the bundle itself is written either
way and records the verdict, and the runtime refuses to load it unless told otherwise. Every
file is written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..config import PipelineConfig
from ..errors import SofttrackError
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register

#: File of the shaped references of the scenarios (``export.references``).
REFERENCES_FILE = "controller_references.json"
#: What the references file says it is, and its layout version.
REFERENCES_FORMAT = "softtrack-controller-references"
REFERENCES_SCHEMA_VERSION = 1


class UncertifiedExport(SofttrackError):
    """An export of a design that is not certified for the robot, without
    ``--allow-uncertified`` (exit 1, like the failing verdict it comes from)."""

    exit_code = 1


def _trajectory_files(config: PipelineConfig, base_dir: Path) -> list[Path]:
    from .scenario_setup import trajectory_files

    return trajectory_files(config, base_dir) if config.export.references else []


def _upstream(config: PipelineConfig) -> tuple[str, ...]:
    return ("assemble", "reduce", "synth-observer", "synth-controller", "certify")


def certification_note(certified: bool | None, verdict: str) -> str:
    """The line every exported file starts with."""
    if certified:
        return "certified for the robot by softtrack certify (verdict: robot)"
    return (f"WARNING: NOT CERTIFIED for the robot (certify verdict: {verdict or 'none'}); "
            "exported with --allow-uncertified: run it at your own risk")


def _references(ctx: StageContext, mech, design, limits, G) -> dict[str, Any]:
    """The shaped reference of every scenario, as the references file's document."""
    from .scenario_setup import shaped_scenarios

    shaped = shaped_scenarios(ctx.config, ctx.base_dir, mech, design, limits, G)
    scenarios = {}
    for item in shaped:
        sc, sh = item.scenario, item.shaped
        scenarios[sc.name] = {
            "kind": sc.kind, "covered_by_certificate": bool(item.covered),
            "method": "unshaped" if sh is None else sh.method,
            "exact": None if sh is None else bool(sh.exact),
            "preview": 0 if sh is None else int(sh.preview),
            "wanted": np.asarray(sc.wanted, float).tolist(),
            "s_star": np.asarray(item.s_star, float).tolist(),
            "push": None if sc.push is None else {"force": sc.push.force.tolist(), "start": sc.push.start,
                                                  "duration": sc.push.duration},
        }
    return {"format": REFERENCES_FORMAT, "schema_version": REFERENCES_SCHEMA_VERSION, "h": float(design.reduced.h),
            "_about": "s_star[k] (T rows) drives Controller.step_with_s_star at sample k; wanted[k] (T+1 rows) "
                      "is the trajectory it was shaped from, about the operating point (docs/runtime.md)",
            "tracked_names": list(mech.tracked_names), "scenarios": scenarios}


def compute(ctx: StageContext) -> StageOutput:
    from ..codecs.design import loop_from_artifacts
    from ..codecs.model import sampled_from_artifact
    from ..export.bundle import build_bundle
    from ..runtime import BUNDLE_FILE, bundle_text
    from ..simulate.closed_loop import ActuatorLimits
    from ..simulate.scenarios import static_gain

    cfg, sim = ctx.config.export, ctx.config.simulate
    certificate = ctx.inputs["certify"]
    certified = bool(certificate.read("certified_for_robot"))
    verdict = str(certificate.read("verdict"))
    if cfg.formats and not certified and not cfg.allow_uncertified:
        raise UncertifiedExport(
            f"export: the design is NOT certified for the robot (certify verdict: {verdict}; see "
            f"{certificate.path.with_suffix('.yaml')}), so {', '.join(cfg.formats)} is refused; "
            "pass --allow-uncertified (export.allow_uncertified: true) to export it anyway, marked as such")
    mech = sampled_from_artifact(ctx.inputs["assemble"]).mech
    design = loop_from_artifacts(ctx.inputs["reduce"], ctx.inputs["synth-observer"], ctx.inputs["synth-controller"])
    if sim.feedforward and design.feedforward is None:
        raise config_error("simulate -> feedforward", "the controller was designed without feedforward")
    if sim.feedforward is False and design.follows_model:
        raise config_error("simulate -> feedforward", "the model-following law needs its feedforward s*")
    limits = ActuatorLimits.from_mechanical(mech)
    provenance = {name: art.content_hash for name, art in sorted(ctx.inputs.items())}
    bundle, notes = build_bundle(
        design, mech, limits, feedforward=sim.feedforward, anti_windup=sim.anti_windup,
        back_calculation_gain=sim.back_calculation_gain, shaping_enabled=sim.shaping.enabled,
        certified=certified, verdict=verdict, provenance=provenance, softtrack_version=__version__)
    text = bundle_text(bundle)
    refs_text = None
    if cfg.references:
        refs = _references(ctx, mech, design, limits, static_gain(mech))
        refs_text = json.dumps(refs, indent=None, sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n"
    note = certification_note(certified, verdict)
    payload = {"bundle_json": text, "references_json": refs_text or "", "certified_for_robot": certified,
               "verdict": verdict, "formats_json": json.dumps(list(cfg.formats))}

    def write_files() -> Path:
        from ..artifacts import write_text_atomic

        path = ctx.out_dir / BUNDLE_FILE
        write_text_atomic(path, text)
        if refs_text is not None:
            write_text_atomic(ctx.out_dir / REFERENCES_FILE, refs_text)
        return path

    written: list[Path] = []

    def write_format(fmt: str):
        def write() -> Path:
            paths = _write_format(fmt, bundle, ctx, note)
            written.extend(paths)
            return paths[0]
        return write

    def summary(reporter) -> None:
        ref = {"exact-inverse": f"shaped on line by the exact inverse (S1), {bundle.preview} sample(s) of preview",
               "wanted-as-reference": "s* = the wanted outputs (no preview)",
               "offline": f"offline only ({notes['shaping_why']})"}[bundle.shaping]
        reporter.info(
            f"export: controller bundle for {bundle.m} cables, {bundle.p_m} measured and {bundle.p_t} tracked "
            f"outputs, {bundle.n_observer} observer states, h = {bundle.h:g} s; {bundle.reference_kind} law, s* {ref}; "
            f"anti-windup {bundle.anti_windup}; tracked outputs "
            + ("from the measured ones" if notes["tracked_map"] else "measured separately (pass tracked=)"))
        if bundle.certified:
            reporter.info("export: the design is certified for the robot")
        else:
            reporter.warn(f"export: the design is NOT certified for the robot ({verdict})"
                          + ("; exported anyway (--allow-uncertified), every file says so" if cfg.formats else
                             "; the runtime refuses the bundle unless allow_uncertified=True"))
        if written:
            reporter.info("export: " + ", ".join(p.name for p in written))

    side = [write_files] + [write_format(f) for f in cfg.formats]
    return StageOutput(payload=payload, summary=summary, side_files=side)


def format_files(fmt: str, cfg) -> list[str]:
    """The names of the files one export format writes (``cfg``: the ``export`` section)."""
    from ..export.c_code import c_files
    from ..export.matlab import MATLAB_FILES
    from ..export.ros2 import params_file
    from ..export.sofa import SOFA_FILE

    return {"c": list(c_files(cfg.c_prefix)), "matlab": list(MATLAB_FILES), "sofa": [SOFA_FILE],
            "ros2": [params_file(cfg.ros2_node)]}[fmt]


def _write_format(fmt: str, bundle, ctx: StageContext, note: str) -> list[Path]:
    """The files of one export format (writers: :mod:`softtrack_cli.export`)."""
    cfg = ctx.config.export
    if fmt == "c":
        from ..export.c_code import write_c
        from ..runtime import conditional_projections

        table = conditional_projections(bundle.L_i) if bundle.anti_windup == "conditional" else None
        return write_c(bundle, ctx.out_dir, note, prefix=cfg.c_prefix, conditional_table=table)
    if fmt == "matlab":
        from ..export.matlab import write_matlab

        reduced = ctx.inputs["reduce"]
        return write_matlab(bundle, ctx.out_dir, note, A_r=reduced.read("A"), B_r=reduced.read("B"),
                            C_r=reduced.read("C_m"), C_rt=reduced.read("C_t"), W=reduced.read("W"),
                            C_full=_full_output_matrix(ctx))
    if fmt == "sofa":
        from ..export.sofa import write_sofa
        from ..units import factor

        units = dict(length=cfg.scene_units.length, mass=cfg.scene_units.mass)
        return write_sofa(bundle, ctx.out_dir, note, length_unit=units["length"], mass_unit=units["mass"],
                          length_to_m=float(factor("length", **units)), force_to_N=float(factor("force", **units)))
    if fmt == "ros2":
        from ..export.ros2 import write_ros2

        return write_ros2(bundle, ctx.out_dir, note, node=cfg.ros2_node)
    raise config_error("export -> formats", f"unknown format {fmt!r}")  # pragma: no cover (schema)


def _full_output_matrix(ctx: StageContext):
    """``[0, C_m]`` (p_m, 2n) sparse: the measured outputs of the full state ``x = (v, q)``."""
    import scipy.sparse as sp

    C_m = sp.csr_matrix(ctx.inputs["assemble"].read("C_m"))
    return sp.hstack([sp.csr_matrix(C_m.shape), C_m], format="csc")


def run_export(config_path: Path, *, out_dir: Path | None, force: bool, reporter: Any,
               formats: list[str] | None = None, allow_uncertified: bool = False) -> Path:
    """``softtrack export CONFIG``: the stage with the command line's formats.

    Parameters
    ----------
    formats : list of str or None
        Override ``export.formats`` (each one of :data:`~softtrack_cli.export.FORMATS`; a
        comma-separated item counts as several). None: the config's.
    allow_uncertified : bool
        Override ``export.allow_uncertified`` when true.

    Raises
    ------
    ConfigError
        An unknown or repeated format.
    """
    from ..config import load_config
    from ..errors import ConfigError
    from ..export import FORMATS
    from . import out_dir_for, run_stage_for

    config, base_dir = load_config(Path(config_path))
    update: dict[str, Any] = {}
    if formats is not None:
        chosen = [f.strip() for item in formats for f in str(item).split(",") if f.strip()]
        unknown = [f for f in chosen if f not in FORMATS]
        if unknown:
            raise ConfigError(f"--format {unknown[0]!r}: not a format; formats are {', '.join(FORMATS)}")
        if len(set(chosen)) != len(chosen):
            raise ConfigError(f"--format: a format is given twice ({', '.join(chosen)})")
        update["formats"] = chosen
    if allow_uncertified:
        update["allow_uncertified"] = True
    if update:
        config = config.model_copy(update={"export": config.export.model_copy(update=update)})
    out = out_dir_for(config, Path(config_path), out_dir)
    from ..runtime import BUNDLE_FILE

    expected = [BUNDLE_FILE] + [name for fmt in config.export.formats for name in format_files(fmt, config.export)]
    missing = [name for name in expected if not (out / name).is_file()]
    if missing and not force and (out / "export.h5").is_file():
        reporter.info(f"export: {', '.join(missing)} missing from {out}: writing the export again")
        force = True
    return run_stage_for("export", config, base_dir, out, force=force, reporter=reporter)


register(
    Stage(
        name="export",
        help=STAGE_HELP["export"],
        sections=lambda config: ("simulate", "export"),
        upstream=_upstream,
        input_files=lambda config, base: _trajectory_files(config, base),
        compute=compute,
    )
)
