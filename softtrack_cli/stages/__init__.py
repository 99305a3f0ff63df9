"""Stage adapters: config + upstream artifacts → core library → artifact.

Each stage is a :class:`Stage` with the config sections it depends on, the upstream stages
it reads, and a ``compute`` function. :func:`run_stage` does what every stage shares:
validate the config, locate the artifact folder, check the upstream artifacts (kind,
schema, freshness, recursively), skip the work when the stage's own artifact is already up
to date (unless ``--force``), and write the result atomically with its provenance.

Layers: the stage modules (``*_stage.py``, ``synth_stages.py``; the registry
:mod:`softtrack_cli.stage_list` names them) import no other stage module. What several
stages share lives below them: this module, the setup modules beside them
(:mod:`.scenario_setup`, :mod:`.nonlinear_setup`, :mod:`.mesh_setup`, :mod:`.design_choice`,
:mod:`.other_models`, :mod:`.convergence_report`) and the artifact codecs
(:mod:`softtrack_cli.codecs`), through which every stage reads what another wrote
(tests/test_stage_layers.py).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from ..artifacts import (Artifact, artifact_path, open_artifact, prepare_folder, remove_stale_temporaries, staleness,
                         write_artifact)
from ..config import PipelineConfig, load_config
from ..errors import ArtifactError, ConfigError, InputError, ResourceError, SofttrackError


class StageFailed(SofttrackError):
    """The stage ran and wrote its artifact, but its verdict is a failure (exit 1)."""

    exit_code = 1


@dataclass
class StageContext:
    """What a stage's ``compute`` gets."""

    config: PipelineConfig
    base_dir: Path
    out_dir: Path
    reporter: Any
    inputs: dict[str, Artifact] = field(default_factory=dict)

    def resolve(self, path: Path) -> Path:
        """A path from the config, relative to the config file's folder."""
        path = Path(path)
        return path if path.is_absolute() else (self.base_dir / path)


@dataclass
class StageOutput:
    """What a stage's ``compute`` returns: the artifact payload and the summary to print."""

    payload: Mapping[str, Any]
    summary: Callable[[Any], None] | None = None
    #: Side files (ParaView meshes, plots) written after the artifact, each atomically.
    side_files: list[Callable[[], Path]] = field(default_factory=list)
    #: Wall times (s) of the work, recorded in the file but outside its content hash, so
    #: that a rerun on the same inputs gives the same hash.
    timings: dict[str, float] = field(default_factory=dict)
    #: A verdict that makes the command fail after the artifact is written, e.g. "not
    #: certified" (a message: exit 1, and ``run`` goes on with the stages that do not need
    #: it), or an error raised as it is (its own exit code; ``run`` stops there).
    failure: str | SofttrackError | None = None


@dataclass(frozen=True)
class Stage:
    """One pipeline stage."""

    name: str
    help: str
    sections: Callable[[PipelineConfig], tuple[str, ...]]
    upstream: Callable[[PipelineConfig], tuple[str, ...]]
    input_files: Callable[[PipelineConfig, Path], list[Path]]
    compute: Callable[[StageContext], StageOutput]
    #: For an up-to-date artifact: the failure it records, if any (same exit as a fresh run).
    outcome: Callable[[Artifact], str | SofttrackError | None] | None = None


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes (an input file is part of a stage's provenance)."""
    hasher = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            hasher.update(chunk)
    return hasher.hexdigest()


def provenance_sections(stage: Stage, config: PipelineConfig, base_dir: Path) -> dict[str, Any]:
    """The config sections a stage depends on, plus the hashes of its input files."""
    sections = config.section(*stage.sections(config))
    files = {}
    for path in stage.input_files(config, base_dir):
        if not path.is_file():
            raise InputError(f"{path}: input file not found")
        files[str(path.name)] = file_sha256(path)
    if files:
        sections["input_files"] = files
    return sections


def out_dir_for(config: PipelineConfig, config_path: Path, out_dir: Path | None) -> Path:
    """The artifact folder: ``--out``, else the config's ``output_dir``, else build/<stem>."""
    if out_dir is not None:
        return Path(out_dir)
    if config.output_dir is not None:
        return Path(config.output_dir)
    return Path("build") / Path(config_path).stem


def fresh_artifact(
    stage_name: str,
    config: PipelineConfig,
    base_dir: Path,
    out_dir: Path,
    _cache: dict[str, Artifact] | None = None,
) -> Artifact:
    """Open the artifact of ``stage_name`` and check that it and its upstream are up to date.

    Raises
    ------
    ArtifactError
        Missing, wrong kind, bad schema, truncated or stale (naming the stage to run).
    """
    cache = {} if _cache is None else _cache
    if stage_name in cache:
        return cache[stage_name]
    stage = STAGES[stage_name]
    artifact = open_artifact(artifact_path(out_dir, stage_name), stage_name)
    upstream = {
        name: fresh_artifact(name, config, base_dir, out_dir, cache) for name in stage.upstream(config)
    }
    why = staleness(artifact, provenance_sections(stage, config, base_dir), upstream)
    if why is not None:
        raise ArtifactError(
            f"{artifact.path}: stale artifact of stage '{stage_name}': {why}; "
            f"run `softtrack {stage_name}` again"
        )
    cache[stage_name] = artifact
    return artifact


def run_stage(
    stage_name: str,
    config_path: Path,
    *,
    out_dir: Path | None = None,
    force: bool = False,
    reporter: Any,
) -> Path:
    """Run one stage from a config file; returns the artifact path.

    Raises
    ------
    SofttrackError
        Any user-facing failure (config, input, artifact, design, numerics).
    """
    config, base_dir = load_config(Path(config_path))
    out = out_dir_for(config, Path(config_path), out_dir)
    return run_stage_for(stage_name, config, base_dir, out, force=force, reporter=reporter)


def run_stage_for(stage_name: str, config: PipelineConfig, base_dir: Path, out: Path, *,
                  force: bool = False, reporter: Any) -> Path:
    """Run one stage of a loaded config into ``out`` (:func:`run_stage` without the file)."""
    from ..preflight import check

    if stage_name != "mesh":  # the design's refusals, before assemble or anything after it runs
        check(config)
    stage = STAGES[stage_name]
    prepare_folder(out, create=False)  # a file, or under a file: said before "missing artifact"
    upstream = {name: fresh_artifact(name, config, base_dir, out) for name in stage.upstream(config)}
    sections = provenance_sections(stage, config, base_dir)
    target = artifact_path(out, stage_name)
    remove_stale_temporaries(out)  # what writers killed earlier left (never a live writer's)
    if target.exists() and not force:
        try:
            existing = open_artifact(target, stage_name)
            if staleness(existing, sections, upstream) is None:
                with contextlib.suppress(OSError):  # a read-only folder: nothing to redo all the same
                    os.utime(target)  # so that make sees the target as new
                reporter.info(f"{stage_name}: {target} is up to date (use --force to recompute)")
                failure = stage.outcome(existing) if stage.outcome is not None else None
                if failure:
                    raise failure if isinstance(failure, SofttrackError) else StageFailed(failure)
                return target
        except ArtifactError:
            pass  # unreadable or foreign: recompute and replace it
    prepare_folder(out)  # a folder that cannot take the result is refused before the work
    ctx = StageContext(config=config, base_dir=base_dir, out_dir=out, reporter=reporter, inputs=upstream)
    start = time.perf_counter()
    try:
        output = stage.compute(ctx)
    except MemoryError:
        raise ResourceError(f"{stage_name}: out of memory (the model is too large for this machine: a coarser "
                            "mesh, a lower reduce.order or fewer bound trajectories need less)") from None
    timings = {"stage_s": time.perf_counter() - start, **output.timings}
    write_artifact(target, stage_name, output.payload, config_sections=sections, upstream=upstream, timings=timings)
    written = [write() for write in output.side_files]
    if output.summary is not None:
        output.summary(reporter)
    reporter.info(f"{stage_name}: wrote {target}" + "".join(f", {p}" for p in written))
    if output.failure:
        raise output.failure if isinstance(output.failure, SofttrackError) else StageFailed(output.failure)
    return target


def config_error(path: str, message: str) -> ConfigError:
    """A ConfigError located at a key path (``mesh -> cables[1] -> points[2]``)."""
    return ConfigError(f"[{path}] {message}")


STAGES: dict[str, Stage] = {}


def _load_stages() -> None:
    """Import the stage modules of the registry (:mod:`softtrack_cli.stage_list`), each of
    which registers its stages; every stage listed there must then be registered."""
    import importlib

    from ..stage_list import STAGE_HELP, STAGE_MODULES

    for module in STAGE_MODULES:
        importlib.import_module(f"{__name__}.{module}")
    missing = [name for name in STAGE_HELP if name not in STAGES]
    if missing:
        raise RuntimeError(f"stages {missing} are listed in softtrack_cli/stage_list.py but no module registers them")


def register(stage: Stage) -> Stage:
    """Add a stage to the registry under a name of :data:`~softtrack_cli.stage_list.STAGE_HELP`
    (the CLI's commands come from that list)."""
    from ..stage_list import STAGE_HELP

    if stage.name not in STAGE_HELP:
        raise RuntimeError(f"stage {stage.name!r} is not in softtrack_cli/stage_list.py")
    STAGES[stage.name] = stage
    return stage


_load_stages()
