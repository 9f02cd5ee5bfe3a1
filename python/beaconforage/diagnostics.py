"""Bad input as one line a person can act on: pydantic's errors put into a `ScenarioError`,
shared so that scenario, experiment, reading and robot files and `--set` all fail alike."""

from __future__ import annotations

import difflib
import json
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticCustomError

from beaconforage.errors import ScenarioError

__all__ = ["constraint", "format_value", "model_in", "translate"]


def constraint(key: str, shown: str | None, reason: str, keys: Sequence[str] = ()) -> PydanticCustomError:
    """A rule across keys broken, as `translate` reads it: reported at the dotted `key` with
    the value as the file shows it (None for none); `keys` are the others that share the
    blame (an override of any of them is named)."""
    return PydanticCustomError(
        "scenario_constraint",
        "{key} = {value}: {reason}",
        {"key": key, "value": shown, "reason": reason, "keys": list(keys)},
    )


def translate(
    error: Any,
    data: Mapping[str, Any],
    source: str,
    override_sources: Mapping[tuple[str, ...], str],
    more: int,
    root: type[BaseModel],
) -> ScenarioError:
    """One validation error of `root`'s file as a ScenarioError.

    Args:
        error: One of pydantic's `ValidationError.errors()`, its location as the file
            writes it.
        data: The file's tables, as validated.
        source: The file, as the message names it.
        override_sources: The override each key was set by, named instead of the file
            when the bad value (or a table containing it) came from one.
        more: How many further errors there were.
        root: The model the file was validated as.
    """
    kind: str = error["type"]
    ctx: dict[str, Any] = error.get("ctx") or {}
    loc: tuple[str | int, ...] = tuple(error["loc"])
    blamed: list[tuple[str, ...]] = []
    if kind == "scenario_constraint":
        key, value = ctx["key"], ctx["value"]
        loc = tuple(key.replace("[", ".").replace("]", "").split("."))
        blamed = [tuple(k.split(".")) for k in ctx.get("keys", [])]
    elif kind in ("union_tag_invalid", "union_tag_not_found"):
        loc = (*loc, "kind")
        key = _dotted(loc)
        value = format_value(ctx["tag"]) if kind == "union_tag_invalid" else None
    else:
        key = _dotted(loc)
        value = None if kind == "missing" else format_value(error["input"])
    # Name the override when the bad value (or a table containing it) came from one.
    path = tuple(str(part) for part in loc)
    for override_path, override_source in override_sources.items():
        for blame in [path, *blamed]:
            if blame[: len(override_path)] == override_path or override_path[: len(blame)] == blame:
                source = override_source
    reason = _reason(kind, ctx, loc, error["msg"], root)
    return ScenarioError(source, reason, key or None, value, more)


def _reason(kind: str, ctx: Mapping[str, Any], loc: tuple[str | int, ...], msg: str, root: type[BaseModel]) -> str:
    match kind:
        case "greater_than":
            return (
                "must be positive" if ctx["gt"] == 0 else f"must be greater than {_num(ctx['gt'])}"
            )
        case "greater_than_equal":
            return f"must be at least {_num(ctx['ge'])}"
        case "less_than_equal":
            return f"must be at most {_num(ctx['le'])}"
        case "less_than":
            return f"must be less than {_num(ctx['lt'])}"
        case "extra_forbidden":
            # `source` and `reading` are filled in by the loaders, never written in a file.
            known = [name for name in _model_at(loc[:-1], root).model_fields if name not in ("source", "reading")]
            close = difflib.get_close_matches(str(loc[-1]), known, n=1)
            if close:
                return f"unknown key (did you mean {close[0]}?)"
            return f"unknown key (known: {', '.join(known)})"
        case "missing":
            return "missing key"
        case "int_type" | "int_parsing" | "int_from_float":
            return "must be an integer"
        case "float_type" | "float_parsing":
            return "must be a number"
        case "finite_number":
            return "must be a finite number"
        case "string_type":
            return "must be a string"
        case "string_too_short":
            return "must not be empty"
        case "too_short":
            return "must not be empty" if ctx["min_length"] == 1 else f"must have at least {ctx['min_length']} items"
        case "bool_type" | "bool_parsing":
            return "must be true or false"
        case "literal_error":
            return f"must be one of {ctx['expected']}"
        case "model_type" | "model_attributes_type" | "dict_type":
            return "must be a table"
        case "list_type":
            return "must be a list"
        case "union_tag_invalid":
            return f"unknown event kind (known: {ctx['expected_tags']})"
        case "union_tag_not_found":
            return "missing key"
        case "scenario_constraint":
            return ctx["reason"]
        case _:
            return msg


def _model_at(loc: tuple[str | int, ...], root: type[BaseModel]) -> type[BaseModel]:
    """The model class describing the table at `loc` of `root` (list indices step into
    items)."""
    model: type[BaseModel] = root
    for part in loc:
        if isinstance(part, str):
            model = model_in(model.model_fields[part].annotation) or model
    return model


def model_in(annotation: Any) -> type[BaseModel] | None:
    """The first model class in an annotation such as `list[Annotated[Union[X], ...]]`."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for inner in getattr(annotation, "__args__", ()):
        if found := model_in(inner):
            return found
    return None


def _num(bound: float) -> str:
    """A bound as a person writes it: `1`, not `1.0`; `4294967295`, not `4.29e+09`."""
    return str(int(bound)) if float(bound).is_integer() else f"{bound:g}"


def _dotted(loc: Sequence[str | int]) -> str:
    text = ""
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else part
    return text


def format_value(value: Any, limit: int = 60) -> str:
    """A value as TOML would write it, shortened to one short line."""
    if isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{k} = {format_value(v)}" for k, v in value.items()) + "}"
    elif isinstance(value, list):
        text = "[" + ", ".join(format_value(v) for v in value) + "]"
    else:
        text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
