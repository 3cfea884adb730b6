"""The house: the package's sub-packages stand in an order (core at the bottom, apps at the
top), and a module imports only from its own sub-package and the ones below it (module
level and function level, ``__main__`` blocks included, and the modules that the
``dancejax`` command's registry imports by name, ``Command(name, "dancejax.X", ...)``),
with no circle anywhere. The
README's module table names every module once, by sub-package, in that order; within a
sub-package each module imports only the ones listed before it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "dancejax"

# Bottom to top: a sub-package may import those before it, never one after it.
ORDER = ("core", "motion", "formats", "audio", "nn", "corpus", "dancing", "training",
         "evaluate", "apps")


def modules() -> dict[str, Path]:
    """Dotted names below ``dancejax`` (``"corpus.dataset"``; a sub-package's face is
    ``"corpus"``, the package itself ``""``) -> their files."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if "vendor" in path.parts:
            continue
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


def level(module: str) -> int:
    """Where a module stands: its sub-package's place in ORDER; the package's own
    ``__init__`` and ``__main__`` stand above them all."""
    top = module.split(".")[0]
    return ORDER.index(top) if top in ORDER else len(ORDER)


def readme_table() -> list[tuple[str, list[str]]]:
    """The README's module table, row by row: ``(sub-package, [modules])`` (``| core |
    `dancejax/core/errors.py`, ... | ... |``)."""
    text = (REPO / "README.md").read_text("utf-8")
    table = text[text.index("| package | modules | what |"):].split("\n\n")[0]
    rows = []
    for package, cell in re.findall(r"^\| `?(\w+)`? \| ([^|]+) \|", table, re.M):
        paths = re.findall(r"`dancejax/([^`]+)\.py`", cell)
        if not paths:  # the header
            continue
        rows.append((package, [p.replace("/", ".").removesuffix(".__init__") for p in paths]))
    return rows


def test_the_sub_packages_are_the_order():
    found = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file())
    assert found == sorted(ORDER)
    flat = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert flat == ["__init__.py", "__main__.py"], "a module outside the sub-packages"


def test_no_sub_package_takes_a_name_of_the_public_api():
    """``dancejax.dance`` is the function (``dancejax.__all__``): a sub-package of that name
    would replace it as an attribute of the package once anything imported from it."""
    import dancejax

    assert sorted(set(ORDER) & set(dancejax.__all__)) == []


def test_no_import_circle():
    assert circles(graph()) == []


def test_no_module_imports_a_sub_package_above_its_own():
    edges = graph()
    climbs = [f"{a} -> {b}" for a in sorted(edges) for b in sorted(edges[a])
              if level(b) > level(a)]
    assert climbs == []


def test_the_readmes_table_names_every_module_by_sub_package_in_order():
    rows, edges = readme_table(), graph()
    listed = [m for _, ms in rows for m in ms]
    assert len(listed) == len(set(listed)), "a module is in the table twice"
    named = {m for m in edges if m.split(".")[0] in ORDER and "." in m}
    assert sorted(named - set(listed)) == [], "modules missing from the README's table"
    assert sorted(set(listed) - named) == [], "the README lists modules that do not exist"
    for package, ms in rows:
        assert package in ORDER and all(m.split(".")[0] == package for m in ms), package
    packages = [p for p, _ in rows]
    assert sorted(packages, key=ORDER.index) == packages, "the rows are not in ORDER"
    assert list(dict.fromkeys(packages)) == list(ORDER)


def test_within_a_sub_package_a_module_imports_only_those_listed_before_it():
    """So the table reads bottom-up inside each row group, as the sub-packages do."""
    edges = graph()
    before: set[str] = set()
    for _, ms in readme_table():
        for m in ms:
            inside = {d for d in edges[m] if d.split(".")[0] == m.split(".")[0] and "." in d}
            assert inside <= before, f"{m} imports {sorted(inside - before)}, listed later"
            before.add(m)


def test_the_sub_packages_faces_hold_no_code_of_their_own():
    """A sub-package's ``__init__`` is its face: a docstring (and, for ``evaluate``, the
    names it hands on); nothing imports a face (each module is imported by its path)."""
    edges = graph()
    for package in ORDER:
        init = PACKAGE / package / "__init__.py"
        body = ast.parse(init.read_text("utf-8")).body
        defs = [n for n in body if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
        assert defs == [], package
    faces = [f"{a} -> {b}" for a in sorted(edges) for b in sorted(edges[a]) if b in ORDER]
    assert faces == []


def test_the_checker_sees_function_level_and_main_block_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import os\n\ndef f():\n    from dancejax.apps import cli\n\n"
                   "if __name__ == '__main__':\n    from dancejax.evaluate import pipeline\n"
                   "C = (Command('live', 'dancejax.apps.live', 'add', 'run', 'x'),)\n")
    assert imports(src, {"apps", "apps.cli", "apps.live", "evaluate", "evaluate.pipeline"}) == {
        "apps.cli", "apps.live", "evaluate.pipeline"}
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert level("core.io") < level("motion.bvh") < level("apps.cli") < level("__main__")
