"""Plain Python values for the YAML and JSON files written beside the artifacts."""

from __future__ import annotations

from typing import Any

import numpy as np


def plain(obj: Any) -> Any:
    """``obj`` with numpy arrays, scalars and tuples made lists, floats, ints and bools, and
    dict keys made strings, recursively (what ``yaml.safe_dump`` and ``json.dumps`` take)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def json_number(value: Any) -> Any:
    """``json.dumps``'s ``default`` for the numbers a method's ``info`` holds: arrays as
    lists, complex values (IRKA's shifts) as ``[re, im]``, numpy scalars as Python ones, and
    anything else as its text."""
    if isinstance(value, np.ndarray):
        return value.tolist() if not np.iscomplexobj(value) else [[z.real, z.imag] for z in value.ravel()]
    if isinstance(value, (complex, np.complexfloating)):
        return [float(value.real), float(value.imag)]
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
