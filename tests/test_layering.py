"""The layering: which package may import which, read off the source with `ast` (lazy imports included).

    core                      imports nothing of linkvla
    runtime, sim              core
    bridge                    core, runtime
    export (torch)            core, runtime, sim
    train (torch)             core, runtime, sim, export
    bench                     any package: the benchmarks measure them all (torch imported only where one runs)
    entry points              anything: the modules of [project.scripts] are the only ones that wire packages

No library module imports an entry point, no package imports one above it, the packages form no cycle and
neither do the modules (imports for type checking only left out there: they never run), and torch stays out of everything the vehicle runs. docs/model.md, runtime.md and bridge.md draw the
measured graph; the last test checks that their pictures are that graph.
"""

from __future__ import annotations

import ast
import functools
import graphlib
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PACKAGE_DIRS = {name.split(".")[1]: ROOT / d for name, d in PYPROJECT["tool"]["setuptools"]["package-dir"].items()
                if name != "linkvla"}
ENTRY_POINTS = {target.split(":")[0] for target in PYPROJECT["project"]["scripts"].values()}
ALLOWED = {
    "core": set(),
    "runtime": {"core"},
    "sim": {"core"},
    "bridge": {"core", "runtime"},
    "export": {"core", "runtime", "sim"},
    "train": {"core", "runtime", "sim", "export"},
    "bench": {"core", "runtime", "sim", "bridge", "export", "train"},
}
TORCH_FREE = ("core", "runtime", "sim", "bridge")
ENTRY = "entry"  # the entry points' node in the pictures
PICTURES = ("docs/model.md", "docs/runtime.md", "docs/bridge.md")


def module_name(package: str, path: Path) -> str:
    rel = path.relative_to(PACKAGE_DIRS[package]).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join(["linkvla", package, *parts])


def imports_of(path: Path, module: str) -> set[str]:
    """Every module this file imports, absolute; relative imports resolved against its package."""
    return _imports_in(ast.parse(path.read_text(), filename=str(path)), module, path.name == "__init__.py")


def _imports_in(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base if is_package else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            out.add(target)
            out.update(f"{target}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return out


@functools.cache
def source_graph() -> dict[str, set[str]]:
    """linkvla module -> the linkvla modules (or names in them) it imports."""
    graph = {}
    for package, folder in PACKAGE_DIRS.items():
        for path in sorted(folder.rglob("*.py")):
            name = module_name(package, path)
            graph[name] = {m for m in imports_of(path, name) if m == "linkvla" or m.startswith("linkvla.")}
    return graph


def package_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in PACKAGE_DIRS else None


def violations(graph: dict[str, set[str]], entry_points: set[str] = ENTRY_POINTS,
               allowed: dict[str, set[str]] = ALLOWED) -> list[str]:
    """Every import that breaks the layering, as a sentence."""
    out = []
    for module, deps in sorted(graph.items()):
        if module in entry_points:
            continue
        here = package_of(module)
        for dep in sorted(deps):
            there = package_of(dep)
            if any(dep == e or dep.startswith(e + ".") for e in entry_points):
                out.append(f"{module} imports the entry point {dep}: entry points wire packages, nothing imports them")
            elif there is not None and there != here and there not in allowed[here]:
                out.append(f"{module} imports {dep}: {here} may import only {sorted(allowed[here]) or 'nothing of linkvla'}")
    return out


def package_edges(graph: dict[str, set[str]], entry_points: set[str] = ENTRY_POINTS) -> set[tuple[str, str]]:
    """(importer, imported) between packages; the entry points count as one node, ENTRY."""
    edges = set()
    for module, deps in graph.items():
        here = ENTRY if module in entry_points else package_of(module)
        for dep in deps:
            there = package_of(dep)
            if there is not None and there != here:
                edges.add((here, there))
    return edges


def cycles(edges: set[tuple[str, str]]) -> list[list[str]]:
    nodes = {n for e in edges for n in e}
    found, path = [], []

    def visit(n, on_path):
        if n in on_path:
            found.append(path[path.index(n):] + [n])
            return
        on_path.add(n)
        path.append(n)
        for a, b in sorted(edges):
            if a == n:
                visit(b, on_path)
        path.pop()
        on_path.discard(n)

    for n in sorted(nodes):
        visit(n, set())
    return found


def runtime_imports_of(path: Path, module: str) -> set[str]:
    """imports_of, less the imports under `if TYPE_CHECKING:`, which never run."""
    tree = ast.parse(path.read_text(), filename=str(path))
    typing_only = [n for n in ast.walk(tree) if isinstance(n, ast.If)
                   and ast.unparse(n.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")]
    for block in typing_only:
        block.body = []
    return _imports_in(tree, module, path.name == "__init__.py")


def module_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle among the modules of `graph` (module -> the names it imports), or None: graphlib's own check."""
    edges = {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}
    try:
        graphlib.TopologicalSorter(edges).prepare()
    except graphlib.CycleError as e:
        return list(e.args[1])
    return None


# ---- the layering holds -----------------------------------------------------------------------------------
def test_every_package_imports_only_the_layers_below_it():
    assert violations(source_graph()) == []


def test_the_packages_form_no_cycle():
    library = {m: d for m, d in source_graph().items() if m not in ENTRY_POINTS}
    assert cycles(package_edges(library)) == []
    assert cycles({(a, b) for a, deps in ALLOWED.items() for b in deps}) == []


def test_the_modules_form_no_cycle():
    # lazy imports count: one inside a function is a cycle the reader has to untangle all the same
    graph = {}
    for package, folder in PACKAGE_DIRS.items():
        for path in sorted(folder.rglob("*.py")):
            graph[module_name(package, path)] = runtime_imports_of(path, module_name(package, path))
    assert module_cycle(graph) is None, f"import cycle: {' -> '.join(module_cycle(graph))}"


def test_core_and_the_root_package_import_nothing_else_of_linkvla():
    graph = source_graph()
    for module, deps in graph.items():
        if package_of(module) == "core":
            assert {package_of(d) for d in deps} <= {"core", None}, module
            assert "linkvla" not in deps, f"{module} imports the root package"
    root = ROOT / "linkvla" / "__init__.py"
    assert not {m for m in imports_of(root, "linkvla") if m.startswith("linkvla")}


@pytest.mark.parametrize("package", TORCH_FREE)
def test_what_the_vehicle_runs_never_imports_torch(package):
    for path in sorted(PACKAGE_DIRS[package].rglob("*.py")):
        torchy = {m for m in imports_of(path, module_name(package, path)) if m == "torch" or m.startswith("torch.")}
        assert not torchy, f"{path.relative_to(ROOT)} imports {sorted(torchy)}"


# ---- one source per shared fact ----------------------------------------------------------------------------
SHARED = ("PlanSchedule", "PlanTokens", "ATTENDS", "coarse_trajectory", "N_PATH", "N_SPEED", "PATH_SPACING_M",
          "SPEED_INTERVAL_S", "SIMLINGO_CAMERA", "project", "focal_length", "crop_fraction", "IMAGENET_MEAN", "RECIPES",
          "BUNDLE_FORMAT", "BUNDLE_VERSION", "GRAPH_NAMES", "graph_table", "kv_names", "SPECIAL_TOKENS", "TokenLayout",
          "N_GOAL_TOKENS", "HEADER", "DATA_IDS", "STATE_NAMES", "FD_POINTS", "DEADLINE_MS", "HEARTBEAT_MS",
          "HELD_OUT_SEED", "TINY_TEXT_VOCAB", "TINY_TOKENIZER", "DEFAULT_TARGET", "sha256", "cache_dir",
          "default_weights_id")


@functools.cache
def definitions() -> dict[str, list[str]]:
    """Module-level names each module defines (def, class, assignment) -> the modules that define them."""
    out: dict[str, list[str]] = {}
    for package, folder in PACKAGE_DIRS.items():
        for path in sorted(folder.rglob("*.py")):
            for node in ast.parse(path.read_text()).body:
                if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                    names = [node.name]
                elif isinstance(node, (ast.Assign, ast.AnnAssign)):
                    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                    names = [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]
                else:
                    continue
                for name in names:
                    out.setdefault(name, []).append(module_name(package, path))
    return out


@pytest.mark.parametrize("name", SHARED)
def test_each_shared_fact_is_defined_once(name):
    assert len(definitions().get(name, [])) == 1, f"{name} is defined in {definitions().get(name)}"


# ---- the checker itself catches what it must ---------------------------------------------------------------
def test_the_checker_catches_an_upward_import_an_entry_point_import_and_a_cycle():
    graph = {"linkvla.core.codebook": {"linkvla.runtime.engine"},
             "linkvla.runtime.engine": {"linkvla.runtime.cli"},
             "linkvla.runtime.cli": {"linkvla.bridge.service"},
             "linkvla.sim.scene": {"linkvla.core.codebook"}}
    found = violations(graph, entry_points={"linkvla.runtime.cli"})
    assert found == ["linkvla.core.codebook imports linkvla.runtime.engine: core may import only nothing of linkvla",
                     "linkvla.runtime.engine imports the entry point linkvla.runtime.cli: entry points wire packages, "
                     "nothing imports them"]
    assert cycles({("runtime", "bridge"), ("bridge", "runtime"), ("bridge", "core")}) == [
        ["bridge", "runtime", "bridge"], ["runtime", "bridge", "runtime"]]


def test_the_module_cycle_check_finds_a_lazy_cycle_and_leaves_type_checking_imports_out(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import B\n")
    b.write_text("def f():\n    from .a import A\n")
    graph = {"linkvla.sim.a": runtime_imports_of(a, "linkvla.sim.a"), "linkvla.sim.b": runtime_imports_of(b, "linkvla.sim.b")}
    assert module_cycle(graph) is None
    a.write_text("def g():\n    from .b import B\n")
    graph["linkvla.sim.a"] = runtime_imports_of(a, "linkvla.sim.a")
    assert sorted(set(module_cycle(graph))) == ["linkvla.sim.a", "linkvla.sim.b"]


def test_relative_imports_resolve_against_their_package(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("from . import engine\nfrom .phases import Timer\nfrom ..core import schedule\n")
    assert imports_of(f, "linkvla.runtime.x") >= {"linkvla.runtime.engine", "linkvla.runtime.phases",
                                                  "linkvla.core.schedule"}


# ---- the docs draw this graph ------------------------------------------------------------------------------
def drawn_edges(markdown: str) -> set[tuple[str, str]]:
    """The edges of the ```mermaid block under a "Layering" heading."""
    block = re.search(r"#+ [^\n]*[Ll]ayering[^\n]*\n(?:.*?\n)*?```mermaid\n(.*?)```", markdown, re.S)
    assert block, "no mermaid picture under a 'Layering' heading"
    return {(a, b) for a, b in re.findall(r"^\s*(\w+)(?:\[[^\]]*\])?\s*-->\s*(\w+)", block.group(1), re.M)}


@pytest.mark.parametrize("doc", PICTURES)
def test_the_docs_picture_is_the_measured_graph(doc):
    assert drawn_edges((ROOT / doc).read_text()) == package_edges(source_graph())
