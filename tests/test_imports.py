"""The package's import arrows point down: no upward import, no cycle (function-level imports included).

The layer table below is the one of docs/ARCHITECTURE.md (a test checks that both say the same). A
module may import modules of its own layer or of a lower one. A new module must get a row here
and in docs/ARCHITECTURE.md.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fadiv_cli"

# (layer, modules: a name stands for the module and everything under it; `fadiv_cli` is the
# package's __init__ only)
LAYERS = [
    ("base", ["fadiv_cli", "fadiv_cli.errors", "fadiv_cli.runtime", "fadiv_cli.atomic", "fadiv_cli.textio"]),
    ("geometry", ["fadiv_cli.geometry"]),
    ("data", ["fadiv_cli.scenes", "fadiv_cli.trajectories", "fadiv_cli.writers", "fadiv_cli.checkpoint",
              "fadiv_cli.psv", "fadiv_cli.depth_range", "fadiv_cli.metrics", "fadiv_cli.losses",
              "fadiv_cli.synthetic", "fadiv_cli.timing", "fadiv_cli.jobstate",
              "fadiv_cli.depth_export", "fadiv_cli.frame_cameras", "fadiv_cli.sfm"]),
    ("models", ["fadiv_cli.models", "fadiv_cli.models.classic", "fadiv_cli.models.classic.config",
                "fadiv_cli.models.classic.planning", "fadiv_cli.models.classic.matching",
                "fadiv_cli.models.classic.bounds", "fadiv_cli.models.classic.cost",
                "fadiv_cli.models.classic.colour", "fadiv_cli.models.classic.threads",
                "fadiv_cli.models.classic.kernels",
                "fadiv_cli.models.classic.renderer"]),
    ("pipeline", ["fadiv_cli.render", "fadiv_cli.render_job", "fadiv_cli.batch", "fadiv_cli.data",
                  "fadiv_cli.train", "fadiv_cli.preview", "fadiv_cli.evaluation", "fadiv_cli.speed",
                  "fadiv_cli.presets", "fadiv_cli.report", "fadiv_cli.device_checks"]),
    ("cli", ["fadiv_cli.cli", "fadiv_cli.__main__"]),
]


def layer_of(module: str) -> int | None:
    """Index of the layer of `module` (the longest matching name wins), None if it has none."""
    best, best_len = None, -1
    for i, (_, names) in enumerate(LAYERS):
        for name in names:
            under = module.startswith(name + ".") and name != "fadiv_cli"
            if (module == name or under) and len(name) > best_len:
                best, best_len = i, len(name)
    return best


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool, known: set[str]) -> set[str]:
    """The package modules `source` imports, anywhere in it (functions included).

    `from X import Y` counts as importing X.Y when that is a module, else X.
    """
    base = module.split(".") if is_package else module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                head = base[: len(base) - (node.level - 1)]
                target = ".".join(head + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                sub = f"{target}.{a.name}"
                found.add(sub if sub in known else target)
    return {m for m in found if m == "fadiv_cli" or m.startswith("fadiv_cli.")}


def package_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """{module: modules of the package it imports} for every .py file under `root`."""
    files = {module_name(p, root): p for p in root.rglob("*.py")}
    known = set(files)
    return {m: imports_of(p.read_text(), m, p.name == "__init__.py", known) - {m} for m, p in files.items()}


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """'a -> b' for each import of a higher layer, and 'a: no layer' for each module without one."""
    bad = [f"{m}: no layer (add it to LAYERS and docs/ARCHITECTURE.md)" for m in graph if layer_of(m) is None]
    for m, deps in sorted(graph.items()):
        for d in sorted(deps):
            lm, ld = layer_of(m), layer_of(d)
            if lm is not None and ld is not None and ld > lm:
                bad.append(f"{m} ({LAYERS[lm][0]}) -> {d} ({LAYERS[ld][0]})")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


# ---------------------------------------------------------------------------------------------
# the package


def test_no_upward_import():
    assert upward_imports(package_graph()) == []


def listed_but_missing(graph: dict[str, set[str]]) -> list[str]:
    """The modules of LAYERS that are neither a module nor a package of the graph."""
    return [name for _, names in LAYERS for name in names if name not in graph]


def test_every_listed_module_exists():
    assert listed_but_missing(package_graph()) == []


def test_no_import_cycle():
    assert cycles(package_graph()) == []


def test_architecture_doc_has_the_same_layer_table():
    text = (PACKAGE.parent / "docs" / "ARCHITECTURE.md").read_text()
    rows = re.findall(r"^\| *(\d+) *\| *(\w+) *\| *([^|]+)\|", text, flags=re.M)
    doc = [(name, sorted(m.strip(" `") for m in mods.split(","))) for _, name, mods in rows]
    assert doc == [(name, sorted(mods)) for name, mods in LAYERS]


# ---------------------------------------------------------------------------------------------
# the checker itself


def _graph(tmp_path, files: dict[str, str]) -> dict[str, set[str]]:
    root = tmp_path / "fadiv_cli"
    for rel, text in {"__init__.py": "", **files}.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return package_graph(root)


def test_checker_flags_an_upward_import_inside_a_function(tmp_path):
    g = _graph(tmp_path, {"psv.py": "def f():\n    from fadiv_cli.cli.render import render_cmd\n",
                          "cli/__init__.py": "", "cli/render.py": "import fadiv_cli.psv\n"})
    assert g["fadiv_cli.psv"] == {"fadiv_cli.cli.render"}
    assert upward_imports(g) == ["fadiv_cli.psv (data) -> fadiv_cli.cli.render (cli)"]


def test_checker_resolves_relative_and_package_imports(tmp_path):
    g = _graph(tmp_path, {"models/__init__.py": "from .registry import x\n", "models/registry.py": "",
                          "models/loading.py": "from fadiv_cli.models import registry\nfrom . import nope\n"})
    assert g["fadiv_cli.models"] == {"fadiv_cli.models.registry"}
    assert g["fadiv_cli.models.loading"] == {"fadiv_cli.models.registry", "fadiv_cli.models"}


def test_checker_flags_a_cycle_and_a_module_without_layer(tmp_path):
    g = _graph(tmp_path, {"render.py": "import fadiv_cli.batch\n", "batch.py": "from fadiv_cli import render\n",
                          "newthing.py": ""})
    assert cycles(g) == [["fadiv_cli.batch", "fadiv_cli.render"]]
    assert upward_imports(g) == ["fadiv_cli.newthing: no layer (add it to LAYERS and docs/ARCHITECTURE.md)"]


def test_checker_flags_a_listed_module_that_does_not_exist(tmp_path):
    g = _graph(tmp_path, {"render.py": ""})
    assert "fadiv_cli.render" not in listed_but_missing(g)
    assert "fadiv_cli.batch" in listed_but_missing(g)


@pytest.mark.parametrize("module,layer", [("fadiv_cli", "base"), ("fadiv_cli.render_job", "pipeline"),
                                          ("fadiv_cli.render", "pipeline"), ("fadiv_cli.models.classic", "models"),
                                          ("fadiv_cli.cli.render", "cli"), ("fadiv_cli.scenes.colmap", "data")])
def test_layer_of(module, layer):
    assert LAYERS[layer_of(module)][0] == layer
