"""``reduced.h5``: the :class:`~softtrack_cli.reduction.types.ReducedModel` (docs/artifacts.md)."""

from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np

from ..reduction.types import ReducedModel
from . import as_payload
from .plain import json_number


def reduced_to_payload(reduced: ReducedModel) -> dict[str, Any]:
    """The model entries of ``reduced.h5`` (the stage adds its error table and plots' data);
    an absent continuous model (``A_cont``, ``B_cont``) is stored empty, ``info`` as JSON."""
    return {
        "A": reduced.A, "B": reduced.B, "C_m": reduced.C_m, "C_t": reduced.C_t, "V": reduced.V, "W": reduced.W,
        "h": float(reduced.h), "method": reduced.method, "design": reduced.design, "order": int(reduced.r),
        "A_cont": reduced.A_cont if reduced.A_cont is not None else np.zeros((0, 0)),
        "B_cont": reduced.B_cont if reduced.B_cont is not None else np.zeros((0, 0)),
        "info_json": json.dumps(reduced.info, default=json_number, sort_keys=True),
    }


def reduced_from_payload(source: Mapping[str, Any] | Any) -> ReducedModel:
    """Inverse of :func:`reduced_to_payload` (a payload, or a ``reduce`` artifact read whole)."""
    d = as_payload(source)
    A_cont = d["A_cont"] if np.size(d["A_cont"]) else None
    B_cont = d["B_cont"] if np.size(d["B_cont"]) else None
    return ReducedModel(
        A=d["A"], B=d["B"], C_m=d["C_m"], C_t=d["C_t"], V=d["V"], W=d["W"], h=float(d["h"]),
        method=str(d["method"]), design=str(d["design"]), A_cont=A_cont, B_cont=B_cont,
        info=json.loads(d["info_json"]),
    )
