"""Whether the design's free choices come from the search, and the sections they make.

When the config leaves the design free (:func:`uses_tune`), stage ``tune`` searches it and
``synth-observer`` and ``synth-controller`` read the chosen keys from ``tune.h5``
(:func:`effective_section`), listing ``tune`` upstream. ``run``, the Makefile
(:mod:`.tune_free`) and the stages all ask here.
"""

from __future__ import annotations

import json
from typing import Any

from ..config import PipelineConfig


def uses_tune(config: PipelineConfig) -> bool:
    """Whether ``synth-observer`` and ``synth-controller`` take their free choices from the
    search: ``tune.enabled`` is ``auto`` and the config sets none of the searched keys
    (:data:`~softtrack_cli.tune.space.OBSERVER_KEYS`, :data:`~softtrack_cli.tune.space.CONTROLLER_KEYS`)."""
    from ..tune.space import design_is_free

    return config.tune.enabled == "auto" and design_is_free(config.observer.model_fields_set,
                                                            config.controller.model_fields_set)


def effective_section(config: PipelineConfig, section: str, tune_artifact) -> Any:
    """The ``observer`` or ``controller`` section with the search's chosen keys (when the
    design is free and ``tune_artifact`` is given), else as configured.

    Raises
    ------
    ArtifactError
        The artifact has no chosen design (nothing certified).
    """
    from ..errors import ArtifactError

    cfg = getattr(config, section)
    if tune_artifact is None:
        return cfg
    if not bool(tune_artifact.read("found")):
        raise ArtifactError(f"{tune_artifact.path}: the design search certified no design (see tune.yaml); "
                            "give the design keys in the config, or change what tune.yaml suggests")
    chosen = json.loads(tune_artifact.read("chosen_json"))[section]
    return cfg.model_copy(update=chosen)
