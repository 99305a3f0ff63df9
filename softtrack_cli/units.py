"""Scene units: a config written in a SOFA scene's units, converted to SI once on load.

SOFA has no units of its own; a scene is consistent in whatever units its author chose.
SoftRobots scenes are in millimetres, kilograms and seconds (the trunk: a 195 mm body,
``totalMass=0.042``, ``youngModulus=450``, gravity ``-9810``): the force unit is then
kg·mm/s² = 1 mN and the pressure unit mN/mm² = 1 kPa, so ``youngModulus=450`` is 450 kPa.
A config may say so once::

    units: {length: mm, mass: kg}

and every key with a physical dimension is read in those units and converted here, before
validation, so that everything after the config layer is SI (m, kg, s, N, Pa). Time is
always seconds (SOFA scenes use ``dt`` in s), so frequencies stay Hz and Rayleigh
coefficients need no conversion. Defaults are SI values: only the keys a config writes are
converted, except a mesh file's ``scale``, whose default 1 means "the file is in the
config's units" (``default_in_config_units``).

Each key's dimension is declared next to it in :mod:`.config` (``json_schema_extra``
``{"unit": ...}``); :func:`convert_to_si` walks the raw YAML mapping with the schema.
"""

from __future__ import annotations

import typing
from fractions import Fraction
from typing import Any

from pydantic import BaseModel

#: Length units a config may state, as exact factors to metres.
LENGTH_UNITS: dict[str, Fraction] = {"m": Fraction(1), "cm": Fraction(1, 100), "mm": Fraction(1, 1000)}
#: Mass units, as exact factors to kilograms.
MASS_UNITS: dict[str, Fraction] = {"kg": Fraction(1), "g": Fraction(1, 1000)}
#: Time units (SOFA scenes integrate in seconds; kept as a key so a config says so).
TIME_UNITS: dict[str, Fraction] = {"s": Fraction(1)}

#: Dimensions a config key may carry, as exponents of (length, mass, time).
DIMENSIONS: dict[str, tuple[int, int, int]] = {
    "length": (1, 0, 0),
    "mass": (0, 1, 0),
    "force": (1, 1, -2),
    "pressure": (-1, 1, -2),
    "density": (-3, 1, 0),
}
#: Pseudo-dimension of a ``[point, normal]`` pair: the point is a length, the normal a direction.
POINT_AND_DIRECTION = "point_and_direction"


def factor(dimension: str, length: str = "m", mass: str = "kg", time: str = "s") -> Fraction:
    """Exact factor from the given units to SI for a dimension.

    Parameters
    ----------
    dimension : str
        A key of :data:`DIMENSIONS`.
    length, mass, time : str
        Keys of :data:`LENGTH_UNITS`, :data:`MASS_UNITS`, :data:`TIME_UNITS`.

    Returns
    -------
    Fraction
        ``value_SI = factor · value``.
    """
    e_l, e_m, e_t = DIMENSIONS[dimension]
    return LENGTH_UNITS[length] ** e_l * MASS_UNITS[mass] ** e_m * TIME_UNITS[time] ** e_t


def _scale(value: Any, f: Fraction) -> Any:
    """Multiply every number in a (nested) list by ``f``; anything else is left for the
    schema to refuse."""
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return float(value) * f.numerator / f.denominator
    if isinstance(value, (list, tuple)):
        return [_scale(v, f) for v in value]
    return value


def _submodel(annotation: Any) -> tuple[type[BaseModel] | None, bool]:
    """The section model inside an annotation, and whether it is a list of them."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, False
    origin = typing.get_origin(annotation)
    for arg in typing.get_args(annotation):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg, origin is list
        inner, is_list = _submodel(arg)
        if inner is not None:
            return inner, is_list or typing.get_origin(arg) is list
    return None, False


def _variants(annotation: Any) -> list[type[BaseModel]]:
    """Every section model of a (list of a) union annotation, e.g. the trajectory kinds."""
    out = []
    for arg in typing.get_args(annotation):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            out.append(arg)
        else:
            out.extend(_variants(arg))
    return out


def _pick(models: list[type[BaseModel]], raw: Any) -> type[BaseModel] | None:
    """The variant of a tagged union whose ``kind`` literal is the raw item's ``kind``."""
    if not isinstance(raw, dict):
        return None
    for m in models:
        f = m.model_fields.get("kind")
        if f is not None and raw.get("kind") in typing.get_args(f.annotation):
            return m
    return None


def field_dimension(field: Any) -> str | None:
    """The dimension a config field declares, or None."""
    extra = field.json_schema_extra
    return extra.get("unit") if isinstance(extra, dict) else None


def _convert(model: type[BaseModel], raw: Any, units: dict[str, str]) -> Any:
    if not isinstance(raw, dict):
        return raw
    by_key = {}
    for name, field in model.model_fields.items():
        by_key[name] = field
        if field.alias:
            by_key[field.alias] = field
    raw = dict(raw)
    for name, field in model.model_fields.items():
        extra = field.json_schema_extra
        key = field.alias or name
        if isinstance(extra, dict) and extra.get("default_in_config_units") and key not in raw and name not in raw:
            raw[key] = field.default  # e.g. a mesh file's scale: 1 means "in the config's units"
    out = {}
    for key, value in raw.items():
        field = by_key.get(key)
        if field is None or value is None:
            out[key] = value
            continue
        dim = field_dimension(field)
        if dim == POINT_AND_DIRECTION:
            f = factor("length", **units)
            out[key] = [_scale(value[0], f), *value[1:]] if isinstance(value, (list, tuple)) and value else value
        elif dim is not None:
            out[key] = _scale(value, factor(dim, **units))
        else:
            sub, is_list = _submodel(field.annotation)
            variants = _variants(field.annotation)
            if sub is None:
                out[key] = value
            elif is_list and isinstance(value, list):
                if len(variants) > 1:     # a tagged union: each item by its kind
                    out[key] = [_convert(_pick(variants, v) or sub, v, units) for v in value]
                else:
                    out[key] = [_convert(sub, v, units) for v in value]
            else:
                out[key] = _convert(sub, value, units)
    return out


def convert_to_si(model: type[BaseModel], raw: dict[str, Any]) -> dict[str, Any]:
    """Convert the keys of a raw config mapping from its ``units`` to SI.

    Parameters
    ----------
    model : pydantic model class
        The whole-config schema (its fields declare their dimensions).
    raw : dict
        The YAML mapping; ``raw["units"]`` (optional) names ``length``, ``mass``, ``time``.

    Returns
    -------
    dict
        The same mapping with every dimensioned value in SI and ``units`` set to SI.
        Unknown unit names are left alone (the schema refuses them with their key path),
        and so is everything else.
    """
    spec = raw.get("units")
    if not isinstance(spec, dict):
        return raw
    units = {"length": spec.get("length", "m"), "mass": spec.get("mass", "kg"), "time": spec.get("time", "s")}
    if (
        units["length"] not in LENGTH_UNITS
        or units["mass"] not in MASS_UNITS
        or units["time"] not in TIME_UNITS
    ):
        return raw
    if units == {"length": "m", "mass": "kg", "time": "s"}:
        return raw
    converted = _convert(model, raw, units)
    # The values are SI now: say so, so that validating a dump of the config again
    # (``model_validate(config.model_dump())``) does not convert twice.
    converted["units"] = {"length": "m", "mass": "kg", "time": "s"}
    return converted


def is_si(raw: dict[str, Any]) -> bool:
    """True when a raw config states no units or SI ones."""
    spec = raw.get("units")
    if not isinstance(spec, dict):
        return True
    return spec.get("length", "m") == "m" and spec.get("mass", "kg") == "kg"
