"""The convergence report (``convergence.h5``) as ``assemble`` reads it: the model's
discretisation error against a current report, if there is one (method.md §2c).

Apart from stage ``convergence`` itself, so that ``assemble`` reads the report without
importing another stage.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..config import PipelineConfig
from ..errors import ArtifactError

#: The config keys a report must share with the model it judges (assemble checks them).
MATCHED_SECTIONS = ("mesh", "material")
MATCHED_ASSEMBLE_KEYS = ("mass", "actuation")


def discretisation_error(config: PipelineConfig, out_dir: Path, frequencies_hz: np.ndarray) -> dict[str, Any]:
    """The model's frequency error against a current convergence report in ``out_dir``.

    The report is used when it was written by this softtrack code for the same ``mesh``,
    ``material``, ``assemble.mass`` and ``assemble.actuation`` (the element and the rest of
    ``assemble`` do not change what it estimates).

    Returns
    -------
    dict
        ``available`` (0/1), and when available ``reference_hz``, ``relative_error`` (one per
        mode both have), ``reference_method``, ``report_content_hash``; else ``why``.
    """
    import h5py

    from ..artifacts import artifact_path, open_artifact, tool_build

    path = artifact_path(out_dir, "convergence")
    if not path.exists():
        return {"available": 0, "why": "no convergence report (convergence.h5) in the artifact folder: "
                "run softtrack convergence CONFIG"}
    try:
        report = open_artifact(path, "convergence")
        with h5py.File(path, "r") as f:
            sections = json.loads(f.attrs["config_sections"])
    except (ArtifactError, OSError, KeyError, ValueError):
        return {"available": 0, "why": "convergence.h5 is not a readable convergence report"}
    current = config.section(*MATCHED_SECTIONS, "assemble")
    differs = [k for k in MATCHED_SECTIONS if sections.get(k) != current[k]]
    differs += [f"assemble.{k}" for k in MATCHED_ASSEMBLE_KEYS
                if sections.get("assemble", {}).get(k) != current["assemble"][k]]
    if report.tool_build != tool_build():
        differs.append("softtrack code")
    if differs:
        return {"available": 0, "why": f"convergence.h5 is for another {', '.join(differs)}: run softtrack convergence again"}
    ref = np.asarray(report.read("reference/frequencies_hz"), dtype=float)
    k = min(ref.size, np.asarray(frequencies_hz).size)
    return {
        "available": 1,
        "reference_hz": ref[:k],
        "relative_error": np.asarray(frequencies_hz[:k], dtype=float) / ref[:k] - 1.0,
        "reference_method": str(report.read("reference/method")),
        "report_content_hash": report.content_hash,
    }
