"""The code's structure, drawn from its imports: the modules of each crate, and those of
the Python package, form no import circle, so each can be read (and replaced) from the
bottom up (ARCHITECTURE.md)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from conftest import REPO

CRATES = sorted(path.parent.name for path in (REPO / "crates").glob("*/Cargo.toml"))


def imports(crate: str) -> dict[str, set[str]]:
    """Module -> the modules of the same crate it uses (`crate::name`), tests left out."""
    source = REPO / "crates" / crate / "src"
    modules = {path.stem for path in source.glob("*.rs")} - {"lib", "tests", "fixtures"}
    graph = {}
    for module in modules:
        code = (source / f"{module}.rs").read_text().split("#[cfg(test)]")[0]
        code = re.sub(r"//.*", "", code)  # doc links name modules without importing them
        graph[module] = set(re.findall(r"\bcrate::(\w+)", code)) & modules - {module}
    return graph


PACKAGE = REPO / "python" / "beaconforage"


def python_imports() -> dict[str, set[str]]:
    """Module -> the package's modules it imports when it runs, in functions too (lazy
    imports are still uses); imports for type checkers only are left out."""

    def name(path: Path) -> str:
        return path.relative_to(PACKAGE).with_suffix("").as_posix().replace("/", ".").removesuffix(".__init__")

    paths = {name(path): path for path in PACKAGE.rglob("*.py") if path.name != "__init__.py" or path.parent != PACKAGE}
    graph = {}
    for module, path in paths.items():
        used: set[str] = set()
        nodes = [ast.parse(path.read_text())]
        while nodes:
            node = nodes.pop()
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            if isinstance(node, ast.ImportFrom) and node.module == "beaconforage":
                used.update(alias.name for alias in node.names)  # from beaconforage import paper
            elif isinstance(node, ast.ImportFrom) and node.module:
                used.add(node.module)
            elif isinstance(node, ast.Import):
                used.update(alias.name for alias in node.names)
            nodes.extend(ast.iter_child_nodes(node))
        graph[module] = {name.removeprefix("beaconforage.") for name in used} & paths.keys() - {module}
    return graph


def circle(graph: dict[str, set[str]]) -> list[str] | None:
    """A chain of imports that comes back to where it started, if there is one."""
    done: set[str] = set()

    def walk(module: str, path: list[str]) -> list[str] | None:
        for used in sorted(graph[module]):
            if used in path:
                return [*path[path.index(used) :], used]
            if used not in done and (found := walk(used, [*path, used])):
                return found
        done.add(module)
        return None

    return next((found for module in sorted(graph) if (found := walk(module, [module]))), None)


def test_a_circle_is_found_where_there_is_one() -> None:
    assert circle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert circle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


@pytest.mark.parametrize("crate", CRATES)
def test_the_modules_of_a_crate_import_each_other_without_circles(crate: str) -> None:
    graph = imports(crate)
    assert circle(graph) is None, f"{crate}: {' -> '.join(circle(graph) or [])}"


def test_the_modules_of_the_python_package_import_each_other_without_circles() -> None:
    graph = python_imports()
    assert {"run", "checkpoint", "scenario", "overrides", "diagnostics"} <= graph.keys()
    assert "scenario" in graph["run"]  # the drawing sees the package's own imports,
    assert "paper" in graph["report"]  # those of whole modules too
    assert circle(graph) is None, " -> ".join(circle(graph) or [])
