"""Other models of the robot for ``certify`` (``certify.other_models``): built or read.

A model given by ``overrides`` is this config with its ``mesh``, ``material`` or ``assemble``
sections changed; it is meshed and assembled into ``<out>/models/<name>`` by the ordinary
stages (so it is reused while up to date). A model given by ``config`` is another config's
robot, built the same way; one given by ``artifact`` is read as it is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..config import PipelineConfig, format_validation_error, load_config
from ..errors import ConfigError
from . import config_error


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def derived_config(config: PipelineConfig, overrides: dict[str, Any], where: str) -> PipelineConfig:
    """``config`` with ``overrides`` merged into its sections (validated like a config file)."""
    from pydantic import ValidationError

    raw = config.model_dump(mode="json", by_alias=True, exclude_unset=False)
    merged = _merge(raw, overrides)
    try:
        return PipelineConfig.model_validate(merged)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, f"[{where} -> overrides]")) from None


def other_models(config: PipelineConfig, base_dir: Path, out_dir: Path, reporter) -> list[dict]:
    """Each configured other model: ``{"name", "sampled", "source", "content_hash"}``
    (``sampled``: its :class:`~softtrack_cli.codecs.sampled.SampledModel`).

    Raises
    ------
    ConfigError
        A malformed override or config, a missing file.
    """
    from ..artifacts import open_artifact
    from ..ui import Reporter
    from ..codecs.model import sampled_from_artifact
    from . import run_stage_for

    quiet = Reporter(quiet=True)
    out = []
    for i, spec in enumerate(config.certify.other_models):
        where = f"certify -> other_models -> [{i}] ({spec.name})"
        if spec.artifact is not None:
            path = spec.artifact if Path(spec.artifact).is_absolute() else base_dir / spec.artifact
            if not path.is_file():
                raise config_error(where + " -> artifact", f"{path}: not found")
            art = open_artifact(path, "assemble")
            source = str(path)
        else:
            if spec.overrides is not None:
                cfg, bdir = derived_config(config, spec.overrides, where), base_dir
                source = f"this config with {spec.overrides}"
            else:
                path = spec.config if Path(spec.config).is_absolute() else base_dir / spec.config
                if not path.is_file():
                    raise config_error(where + " -> config", f"{path}: not found")
                cfg, bdir = load_config(path)
                source = str(path)
            target = out_dir / "models" / spec.name
            reporter.info(f"certify: model {spec.name!r}: mesh and assemble into {target}")
            run_stage_for("mesh", cfg, bdir, target, reporter=quiet)
            art = open_artifact(run_stage_for("assemble", cfg, bdir, target, reporter=quiet), "assemble")
        out.append({"name": spec.name, "sampled": sampled_from_artifact(art), "source": source,
                    "content_hash": art.content_hash})
    return out
