"""`--set KEY=VALUE` overrides: one way to name a key and give a value, for `--set` and
`--vary` on the command line and the `set` tables of experiment and reading files.

It is hand-rolled, not omegaconf's from_dotlist or pydantic-settings, for two things: a bare
leaf name is looked up in the schema (`--set p_occlude=0.1` sets `probabilities.p_occlude`;
an ambiguous one is refused), and each override keeps its own source, so an error names the
`--set` text (or the experiment or reading file's `set.` key) that was wrong, not the
scenario file.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
from collections.abc import Iterator
from typing import Any

from pydantic import BaseModel

from beaconforage.diagnostics import format_value, model_in
from beaconforage.errors import ScenarioError

__all__ = ["MAX_TOML_NESTING", "Override", "Schema", "apply_override", "nesting", "parse_value", "resolve_key"]


@dataclasses.dataclass(frozen=True)
class Override:
    """One `KEY=VALUE` change applied to the file's contents before validation.

    Attributes:
        key: A dotted path (`probabilities.p_occlude`) or a bare leaf name (`p_occlude`)
            that names exactly one leaf of the schema.
        value: Text is parsed as a TOML value (`1.5`, `true`, `"x"`, `[1, 2]`), and text
            that is not one is taken as a plain string; any other value (a number, a list,
            from an experiment file) is used as it is.
        source: How to name this override in error messages.
    """

    key: str
    value: Any
    source: str = ""

    def __post_init__(self) -> None:
        if not self.source:
            object.__setattr__(self, "source", f"--set {self.key}={self.value}")

    @classmethod
    def parse(cls, text: str) -> Override:
        """Parse `KEY=VALUE` (as given to `--set`).

        Raises:
            ScenarioError: If there is no `=` or no key.
        """
        key, sep, value = text.partition("=")
        if not sep or not key.strip():
            raise ScenarioError(f"--set {text}", "expected KEY=VALUE")
        return cls(key.strip(), value.strip(), f"--set {text}")


@dataclasses.dataclass(frozen=True)
class Schema:
    """The keys overrides can reach in the files of one model (scenario.py makes the
    scenario's, `SCENARIO_KEYS`).

    Attributes:
        root: The model of a whole file.
        one_or_many: Keys that hold a list of tables, or one table written as such (the
            landmarks, `nest`): their fields are reached as those of their table (`nest.x`).
        indexed: List-valued keys whose items an override may reach by index:
            `events.0.width`.
        paths: Every dotted path of the schema, and whether it is a leaf; lists (placed,
            events) are leaves.
    """

    root: type[BaseModel]
    one_or_many: tuple[str, ...] = ()
    indexed: tuple[str, ...] = ()
    paths: dict[str, bool] = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "paths", {".".join(path): leaf for path, leaf in self._schema_paths(self.root)})

    def _schema_paths(
        self, model: type[BaseModel], prefix: tuple[str, ...] = ()
    ) -> Iterator[tuple[tuple[str, ...], bool]]:
        """Every (dotted path, is_leaf) of `model`, under `prefix`."""
        for name, info in model.model_fields.items():
            path = (*prefix, name)
            annotation = info.annotation
            if isinstance(annotation, type) and issubclass(annotation, BaseModel):
                yield path, False
                yield from self._schema_paths(annotation, path)
            elif ".".join(path) in self.one_or_many and (item := model_in(annotation)) is not None:
                yield path, False
                yield from self._schema_paths(item, path)
            else:
                yield path, True


def resolve_key(override: Override, schema: Schema) -> tuple[str, ...]:
    """The path in `schema` that `override`'s key names: the key itself, an item of an
    indexed list (`events.0.width`), or the one leaf of that bare name.

    Raises:
        ScenarioError: For an ambiguous bare name, or a key the schema does not have
            (with the nearest one it has).
    """
    key = override.key
    if key in schema.paths:
        return tuple(key.split("."))
    for list_path in schema.indexed:
        index, _, rest = key.removeprefix(list_path + ".").partition(".")
        if key.startswith(list_path + ".") and index.isdigit() and rest:
            return (*list_path.split("."), index, *rest.split("."))
    leaves = [path for path, leaf in schema.paths.items() if leaf]
    if "." not in key:
        candidates = [path for path in leaves if path.rsplit(".", 1)[-1] == key]
        if len(candidates) == 1:
            return tuple(candidates[0].split("."))
        if candidates:
            raise ScenarioError(
                override.source,
                f"ambiguous key '{key}': could be {', '.join(candidates)}",
            )
    names = list(schema.paths) + sorted({path.rsplit(".", 1)[-1] for path in leaves})
    close = difflib.get_close_matches(key, names, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    raise ScenarioError(override.source, f"unknown key '{key}'{hint}")


MAX_TOML_NESTING = 64
"""The deepest tables or arrays a TOML file or an override's value may hold: a scenario
nests six levels at most (`field.walls[0].points[0][0]`)."""


def nesting(value: Any) -> int:
    """How deep tables and arrays nest in `value` (a scalar is 0), counted without
    recursion, up to one level past `MAX_TOML_NESTING`."""
    deepest, pending = 0, [(value, 0)]
    while pending:
        item, depth = pending.pop()
        if isinstance(item, dict | list) and depth <= MAX_TOML_NESTING:
            children = item.values() if isinstance(item, dict) else item
            pending.extend((child, depth + 1) for child in children)
            deepest = max(deepest, depth + 1)
    return deepest


def parse_value(text: str) -> Any:
    """A TOML value, or the text itself when it is not one (so `name=fast` works), nor
    one nested deeper than `MAX_TOML_NESTING`."""
    try:
        parsed = tomllib.loads(f"value = {text}")
    except (tomllib.TOMLDecodeError, RecursionError):
        return text
    # A value with a newline could smuggle in other keys; then it is just text.
    if list(parsed) != ["value"]:
        return text
    return parsed["value"] if nesting(parsed["value"]) <= MAX_TOML_NESTING else text


def apply_override(data: dict[str, Any], path: tuple[str, ...], value: Any, source: str, schema: Schema) -> None:
    """Set `path` (from `resolve_key`) of a file's tables `data` to `value`, making the
    tables on the way; `source` is the override, as errors name it.

    Raises:
        ScenarioError: If the path runs through a value that is no table, past the end of
            a list, or into a list by a name instead of an index, or sets a list's item.
    """
    landmarks = schema.one_or_many
    if path[0] in landmarks and len(path) > 2 and path[1].isdigit() and not isinstance(data.get(path[0]), list):
        # One landmark, written as a table (or left out): it is item 0, and the only one.
        if path[1] != "0":
            raise ScenarioError(source, f"{path[0]} is one table: item {path[1]} is not there (several are [[{path[0]}]] tables)", ".".join(path[:2]))
        path = (path[0], *path[2:])
    table: Any = data
    for depth, part in enumerate(path[:-1]):
        dotted = ".".join(path[: depth + 1])
        if isinstance(table, list):  # an index into events, beacons.placed or the landmarks
            if not part.isdigit():
                raise _not_an_index(source, path[:depth], part)
            if int(part) >= len(table):
                raise ScenarioError(source, f"no item {part} (there are {len(table)})", dotted)
            child = table[int(part)]
        else:
            indexed = path[depth + 1].isdigit()
            child = table.setdefault(part, [] if ".".join(path[: depth + 1]) in schema.indexed and indexed else {})
        if not isinstance(child, dict | list):
            raise ScenarioError(source, "must be a table", dotted, format_value(child))
        table = child
    if isinstance(table, list):
        if not path[-1].isdigit():
            raise _not_an_index(source, path[:-1], path[-1])
        raise ScenarioError(source, "set a field of the item, not the item", ".".join(path))
    table[path[-1]] = value


def _not_an_index(source: str, listed: tuple[str, ...], part: str) -> ScenarioError:
    """A key that goes into a list (`nest`, written as several) by a field name, not an index."""
    name = ".".join(listed)
    return ScenarioError(source, f"{name} is a list: name an item by its index ({name}.0.{part})", f"{name}.{part}")
