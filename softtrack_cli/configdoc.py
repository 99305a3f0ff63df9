"""The key-by-key config reference (``docs/config.md``), generated from the schema itself.

Run ``python -m softtrack_cli.configdoc > docs/config.md``; a test keeps the file in step.
"""

from __future__ import annotations

import typing
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from .config import PipelineConfig
from .units import POINT_AND_DIRECTION, field_dimension


def _type_name(annotation: Any) -> str:
    if typing.get_origin(annotation) is list and _list_item_variants(annotation):
        return "list[" + " | ".join(v.__name__ for v in _list_item_variants(annotation)) + "]"
    text = str(annotation).replace("typing.", "").replace("pathlib.", "").replace("softtrack_cli.config.", "")
    text = text.replace("<class '", "").replace("'>", "").replace("NoneType", "None")
    return text


def _submodel(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
    return None


def _list_item_model(annotation: Any) -> type[BaseModel] | None:
    """The section model of a ``list[Model]`` (or ``list[Model] | None``) annotation."""
    if typing.get_origin(annotation) is list:
        args = typing.get_args(annotation)
        if args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
            return args[0]
        return None
    for arg in typing.get_args(annotation):
        inner = _list_item_model(arg)
        if inner is not None:
            return inner
    return None


def _list_item_variants(annotation: Any) -> list[type[BaseModel]]:
    """The variants of a ``list[Union[...]]`` of section models tagged by ``kind``."""
    if typing.get_origin(annotation) is list:
        args = typing.get_args(annotation)
        if not args:
            return []
        inner = args[0]
        if typing.get_origin(inner) is typing.Annotated:
            inner = typing.get_args(inner)[0]
        models = [a for a in typing.get_args(inner) if isinstance(a, type) and issubclass(a, BaseModel)]
        if len(models) > 1 and all("kind" in m.model_fields for m in models):
            return models
    return []


def _kind(model: type[BaseModel]) -> str:
    return typing.get_args(model.model_fields["kind"].annotation)[0]


def _converts(field: Any) -> str:
    dim = field_dimension(field)
    if dim is None:
        return ""
    return "length (the point)" if dim == POINT_AND_DIRECTION else dim


def _rows(model: type[BaseModel], prefix: str) -> list[tuple[str, str, str, str, str]]:
    rows = []
    for name, field in model.model_fields.items():
        key = field.alias or name
        path = f"{prefix}.{key}" if prefix else key
        sub = _submodel(field.annotation)
        default = field.default
        if default is PydanticUndefined:
            shown = "required"
        elif isinstance(default, BaseModel):
            shown = "(section)"
        else:
            shown = repr(default)
        if sub is not None and not typing.get_origin(field.annotation) in (list,):
            rows.append((path, sub.__name__, shown, "", (sub.__doc__ or "").strip().splitlines()[0]))
            rows.extend(_rows(sub, path))
        else:
            rows.append((path, _type_name(field.annotation), shown, _converts(field), field.description or ""))
            item = _list_item_model(field.annotation)
            if item is not None:
                rows.extend(_rows(item, f"{path}[]"))
            for variant in _list_item_variants(field.annotation):
                doc = (variant.__doc__ or "").strip().splitlines()[0]
                rows.append((f"{path}[kind: {_kind(variant)}]", variant.__name__, "(item)", "", doc))
                rows.extend(r for r in _rows(variant, f"{path}[{_kind(variant)}]") if not r[0].endswith(".kind"))
    return rows


def config_reference() -> str:
    """The Markdown reference of every config key."""
    lines = [
        "# Config reference",
        "",
        "Generated from `softtrack_cli/config.py` by `python -m softtrack_cli.configdoc`.",
        "All values are SI (m, s, N, kg, Pa; Hz where a key says so), unless the config states",
        "its `units` (e.g. `units: {length: mm}`, as SoftRobots scenes are written): the keys with",
        "a dimension in the \"converts\" column are then read in those units and converted to SI",
        "on load (force = mass·length/s², pressure = force/length², density = mass/length³).",
        "Defaults are SI values. Unknown keys are refused.",
        "",
    ]
    for name, field in PipelineConfig.model_fields.items():
        sub = _submodel(field.annotation)
        if sub is None:
            lines += [f"## `{name}`", "", field.description or "", "", f"type `{_type_name(field.annotation)}`, default `{field.default!r}`", ""]
            continue
        doc = " ".join(line.strip() for line in (sub.__doc__ or "").strip().splitlines())
        lines += [f"## `{name}`", "", doc, "", "| key | type | default | converts | meaning |", "|---|---|---|---|---|"]
        for path, typ, default, conv, desc in _rows(sub, name):
            lines.append(f"| `{path}` | `{typ}` | `{default}` | {conv} | {desc} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    print(config_reference())
