"""The house: the package's imports (module level and function level, ``__main__``
blocks included, and the modules that the ``dancejax`` command's registry imports by name,
``Command(name, "dancejax.X", ...)``) form no circle, and each module imports only from
floors below its own in the README's module table, which names every module on its floor."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "dancejax"


def modules() -> dict[str, Path]:
    """Dotted names below ``dancejax`` (``"data"``, ``"evaluate.pipeline"``; the package
    itself is ``""``) -> their files."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports(path: Path, known: set[str]) -> set[str]:
    """The package's modules that ``path`` imports anywhere in it."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and (
                node.module == "dancejax" or node.module.startswith("dancejax.")):
            base = node.module[len("dancejax."):] if node.module != "dancejax" else ""
            for alias in node.names:
                sub = f"{base}.{alias.name}".lstrip(".")
                found.add(sub if sub in known else base)
        elif isinstance(node, ast.Import):
            found |= {a.name[len("dancejax."):] for a in node.names
                      if a.name.startswith("dancejax.")}
        elif isinstance(node, ast.Call) and _called(node) == "Command" and len(node.args) > 1:
            module = node.args[1]  # cli.COMMANDS: the subcommand's module, imported by name
            if isinstance(module, ast.Constant) and str(module.value).startswith("dancejax."):
                found.add(module.value[len("dancejax."):])
    return {m for m in found if m in known}


def _called(node: ast.Call) -> str | None:
    f = node.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports(path, known) - {name, ""} for name, path in mods.items()}


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def readme_floors() -> dict[str, int]:
    """The README's module table: module -> its floor (``| 3 | `dancejax/gltf.py`, ... |``)."""
    text = (REPO / "README.md").read_text("utf-8")
    table = text[text.index("| floor | module | what |"):].split("\n\n")[0]
    floors = {}
    for number, cell in re.findall(r"^\| (\d+) \| ([^|]+) \|", table, re.M):
        for path in re.findall(r"`dancejax/([^`]+)\.py`", cell):
            name = path.replace("/", ".").removesuffix(".__init__")
            assert name not in floors, f"{name} is on two floors"
            floors[name] = int(number)
    return floors


def test_no_import_circle():
    assert circles(graph()) == []


def test_every_import_goes_down_the_readmes_floors():
    edges, floors = graph(), readme_floors()
    named = {m for m in edges if m}  # the package's own __init__ stands above them all
    assert sorted(named - set(floors)) == [], "modules missing from the README's table"
    assert sorted(set(floors) - named) == [], "the README lists modules that do not exist"
    climbs = [f"{a} ({floors[a]}) -> {b} ({floors[b]})" for a in sorted(named)
              for b in sorted(edges[a]) if floors[b] >= floors[a]]
    assert climbs == []


def test_the_floors_are_as_low_as_the_imports_allow():
    """Each module stands one floor above the highest it imports (so the list is the
    code's, not a looser one that would hide a new climb)."""
    edges, floors = graph(), readme_floors()
    for m, deps in edges.items():
        if m:
            assert floors[m] == 1 + max((floors[d] for d in deps), default=-1), m


def test_the_checker_sees_function_level_and_main_block_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import os\n\ndef f():\n    from dancejax import cli\n\n"
                   "if __name__ == '__main__':\n    from dancejax.evaluate import pipeline\n"
                   "C = (Command('live', 'dancejax.live', 'add', 'run', 'x'),)\n")
    assert imports(src, {"cli", "evaluate", "evaluate.pipeline", "live"}) == {
        "cli", "evaluate.pipeline", "live"}
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
