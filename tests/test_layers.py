"""The package's layers, read from its source: every import (deferred ones and ``TYPE_CHECKING`` ones included) goes
to a module of the same layer or a lower one of the table in docs/design.md, there is no import cycle, and no module
imports or reads another's private names."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ta_torch"
NAMEDTUPLE_API = {"_asdict", "_replace", "_fields", "_make", "_field_defaults"}


def modules(package: Path = PACKAGE) -> dict[str, Path]:
    """``{dotted name relative to the package: file}``; a package's ``__init__`` is named by its package (the top one
    ``__init__``)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1] or ["__init__"]
        out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The package modules ``name`` imports anywhere in its file (deferred and ``TYPE_CHECKING`` imports included).

    ``import ta_torch.x.y`` imports ``x.y`` (or its longest known prefix: ``ta_torch.conf``, the configs, is no
    module of the source tree and counts as nothing); ``from ta_torch import x`` imports ``x``, and the package's
    ``__init__`` when ``x`` is no module; ``from .a import b`` resolves against the module's own package.
    """
    is_pkg = path.name == "__init__.py"
    here = [] if name == "__init__" else name.split(".")
    found = set()

    def known_prefix(parts: list[str]) -> str | None:
        while parts:
            if ".".join(parts) in known:
                return ".".join(parts)
            parts = parts[:-1]
        return None

    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] != "ta_torch":
                    continue
                target = known_prefix(parts[1:]) if len(parts) > 1 else "__init__"
                if target:
                    found.add(target)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = here if is_pkg else here[:-1]
                base = anchor[: len(anchor) - (node.level - 1)] + (node.module.split(".") if node.module else [])
            elif (node.module or "").split(".")[0] == "ta_torch":
                base = node.module.split(".")[1:]
            else:
                continue
            for alias in node.names:
                if ".".join([*base, alias.name]) in known:
                    found.add(".".join([*base, alias.name]))
                else:
                    target = known_prefix(base) if base else "__init__"
                    if target:
                        found.add(target)
    found.discard(name)
    return found


def private_imports(path: Path) -> list[str]:
    """``from ta_torch.x import _y`` lines: a private name of another module."""
    return [f"{node.module}.{a.name}" for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ta_torch")
            for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]


def defined_private_names(files) -> set[str]:
    """Every ``_name`` the package defines: functions, classes, module globals and ``self._name`` attributes."""
    names = set()
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                names.add(node.id)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                names.add(node.attr)
    return {n for n in names if n.startswith("_") and not n.startswith("__")}


def foreign_private_reads(path: Path, private: set[str]) -> list[str]:
    """``obj._name`` where ``obj`` is not ``self``/``cls`` and ``_name`` is one of the package's own private names."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Attribute) and node.attr in private and node.attr not in NAMEDTUPLE_API
                and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))):
            out.append(f"line {node.lineno}: {ast.unparse(node)}")
    return out


def layer_table(design: Path = ROOT / "docs" / "design.md") -> dict[str, int]:
    """``{module: layer index}`` from the ``## Layers`` table of docs/design.md (lowest layer first)."""
    text = design.read_text()
    section = re.search(r"^## Layers\n(.*?)(?=^## |\Z)", text, re.MULTILINE | re.DOTALL)
    assert section, f"{design} has no '## Layers' section"
    rows = [line for line in section.group(1).splitlines() if line.startswith("|")][2:]  # after header and rule
    table = {}
    for index, row in enumerate(rows):
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        for module in (m.strip().strip("`") for m in cells[1].split(",")):
            assert module not in table, f"docs/design.md lists {module} in two layers"
            table[module] = index
    return table


def layer_of(module: str, table: dict[str, int]) -> int | None:
    """The layer of a module: its own row, else its package's (``report`` holds ``report.jobs``)."""
    while module not in table and "." in module:
        module = module.rpartition(".")[0]
    return table.get(module)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


MODULES = modules()
GRAPH = {name: imports(name, path, MODULES) for name, path in MODULES.items()}


def test_the_package_has_no_import_cycle():
    assert cycles(GRAPH) == []


def test_every_module_is_in_the_layer_table_and_imports_only_its_layer_or_lower():
    table = layer_table()
    unplaced = [m for m in MODULES if layer_of(m, table) is None]
    assert unplaced == [], f"modules missing from docs/design.md's layer table: {unplaced}"
    stale = [m for m in table if not any(n == m or n.startswith(m + ".") for n in MODULES)]
    assert stale == [], f"docs/design.md's layer table names modules that do not exist: {stale}"
    upward = [f"{a} (layer {layer_of(a, table)}) imports {b} (layer {layer_of(b, table)})"
              for a, targets in GRAPH.items() for b in sorted(targets) if layer_of(b, table) > layer_of(a, table)]
    assert upward == []


def test_no_module_uses_another_modules_private_names():
    private = defined_private_names(MODULES.values())
    found = {name: private_imports(path) + foreign_private_reads(path, private) for name, path in MODULES.items()}
    assert {name: hits for name, hits in found.items() if hits} == {}


# --- the checks themselves, on small packages that break each rule ---


def _package(tmp_path: Path, files: dict[str, str]) -> dict[str, Path]:
    for rel, text in files.items():
        path = tmp_path / "ta_torch" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return modules(tmp_path / "ta_torch")


def test_a_deferred_import_that_closes_a_cycle_is_found(tmp_path):
    mods = _package(tmp_path, {"__init__.py": "", "a.py": "from ta_torch.b import f\n",
                               "b.py": "def f():\n    from ta_torch import a\n"})
    graph = {n: imports(n, p, mods) for n, p in mods.items()}
    assert graph["b"] == {"a"} and cycles(graph) == [["a", "b"]]


def test_from_the_package_import_of_a_name_goes_through_its_init(tmp_path):
    mods = _package(tmp_path, {"__init__.py": "def __getattr__(n):\n    from ta_torch import api\n",
                               "api.py": "import ta_torch.sim as sim\n", "sim.py": "from ta_torch import api_name\n"})
    graph = {n: imports(n, p, mods) for n, p in mods.items()}
    assert graph == {"__init__": {"api"}, "api": {"sim"}, "sim": {"__init__"}}
    assert cycles(graph) == [["__init__", "api", "sim"]]


def test_relative_imports_resolve_against_their_package(tmp_path):
    mods = _package(tmp_path, {"__init__.py": "", "x.py": "", "sub/__init__.py": "from .a import f\n",
                               "sub/a.py": "from ..x import g\nfrom . import b\n", "sub/b.py": ""})
    assert imports("sub", mods["sub"], mods) == {"sub.a"}
    assert imports("sub.a", mods["sub.a"], mods) == {"x", "sub.b"}


def test_private_names_of_other_modules_are_found(tmp_path):
    mods = _package(tmp_path, {"a.py": "class A:\n    def __init__(self):\n        self._hidden = 1\n",
                               "b.py": "from ta_torch.a import _helper\n\ndef f(obj):\n    return obj._hidden, "
                                       "obj._asdict(), obj._unknown_to_the_package\n"})
    private = defined_private_names(mods.values())
    assert private_imports(mods["b"]) == ["ta_torch.a._helper"]
    assert foreign_private_reads(mods["b"], private) == ["line 4: obj._hidden"]


def test_an_upward_import_is_found(tmp_path):
    design = tmp_path / "design.md"
    design.write_text("# Design\n\n## Layers\n\n| layer | modules |\n|---|---|\n| 0 base | errors, io |\n"
                      "| 1 world | track, report |\n\n## Next\n")
    table = layer_table(design)
    assert table == {"errors": 0, "io": 0, "track": 1, "report": 1}
    assert layer_of("report.jobs", table) == 1 and layer_of("sim", table) is None
    with pytest.raises(AssertionError, match="two layers"):
        design.write_text("## Layers\n\n| layer | modules |\n|---|---|\n| 0 | io |\n| 1 | io |\n")
        layer_table(design)
