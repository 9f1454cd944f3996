"""The layering: which package may import which, read off the source with `ast` (lazy imports included).

    floor 0   core                      imports nothing of linkvla
    floor 1   runtime, sim              core (the world plans through any engine it is handed)
    floor 2   export (torch)            core, runtime, sim
              profiling                 core, runtime
    floor 3   bridge                    core, runtime, profiling (a deployment profile's deadline)
              train (torch)             core, runtime, sim, export, profiling
    floor 4   bench                     every library package: the benchmarks and the closed loop measure them all
    floor 5   apps                      anything: the [project.scripts] entry points, the only modules that wire
                                        packages for a command

Every module is checked, the entry points included: each import goes down a floor or stays in its package, no
module imports an entry point, and neither the packages nor the modules form a cycle (imports for type checking
only left out there: they never run). Torch stays out of everything the vehicle runs: every module of the
torch-free packages, and the entry points of the commands a runtime-only install has, with all they import.
docs/model.md draws the measured graph; the last test checks that its picture is that graph.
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
SCRIPTS = {name: target.split(":")[0] for name, target in PYPROJECT["project"]["scripts"].items()}
ENTRY_POINTS = set(SCRIPTS.values())
ALLOWED = {
    "core": set(),
    "runtime": {"core"},
    "sim": {"core"},
    "export": {"core", "runtime", "sim"},
    "profiling": {"core", "runtime"},
    "bridge": {"core", "runtime", "profiling"},
    "train": {"core", "runtime", "sim", "export", "profiling"},
    "bench": {"core", "runtime", "sim", "export", "profiling", "bridge", "train"},
    "apps": {"core", "runtime", "sim", "export", "profiling", "bridge", "train", "bench"},
}
TORCH_FREE = ("core", "runtime", "sim", "profiling", "bridge")
# the commands of a runtime-only install (pip install linkvla-edge, with the drive and bridge extras at most)
TORCH_FREE_SCRIPTS = ("linkvla-run", "linkvla-demo", "linkvla-profile", "linkvla-eval", "linkvla-drive",
                      "linkvla-can-dump")
PICTURES = ("docs/model.md",)


def floors(allowed: dict[str, set[str]] = ALLOWED) -> dict[str, int]:
    """Each package's floor: one above the highest it may import, core at 0."""
    order = graphlib.TopologicalSorter(allowed).static_order()
    out: dict[str, int] = {}
    for package in order:
        out[package] = 1 + max((out[d] for d in allowed[package]), default=-1)
    return out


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
        here = package_of(module)
        for dep in sorted(deps):
            there = package_of(dep)
            if dep != module and any(dep == e or dep.startswith(e + ".") for e in entry_points):
                out.append(f"{module} imports the entry point {dep}: entry points wire packages, nothing imports them")
            elif there is not None and there != here and there not in allowed[here]:
                out.append(f"{module} imports {dep}: {here} may import only {sorted(allowed[here]) or 'nothing of linkvla'}")
    return out


def package_edges(graph: dict[str, set[str]]) -> set[tuple[str, str]]:
    """(importer, imported) between packages."""
    edges = set()
    for module, deps in graph.items():
        here = package_of(module)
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
    assert cycles(package_edges(source_graph())) == []
    assert cycles({(a, b) for a, deps in ALLOWED.items() for b in deps}) == []


def test_every_import_goes_down_a_floor():
    level = floors()
    up = [(a, b) for a, b in package_edges(source_graph()) if level[b] >= level[a]]
    assert up == [], f"imports that do not go down a floor: {up}"
    assert level["core"] == 0 and max(level.values()) == level["apps"]


def test_the_entry_points_are_the_apps_and_the_apps_are_the_entry_points():
    apps = {m for m in source_graph() if package_of(m) == "apps" and m != "linkvla.apps"}
    assert ENTRY_POINTS <= apps, f"entry points outside apps/: {sorted(ENTRY_POINTS - apps)}"
    assert apps <= ENTRY_POINTS, f"modules in apps/ that no script runs: {sorted(apps - ENTRY_POINTS)}"


def test_the_modules_form_no_cycle():
    # lazy imports count: one inside a function is a cycle the reader has to untangle all the same
    graph = runtime_graph()
    assert module_cycle(graph) is None, f"import cycle: {' -> '.join(module_cycle(graph))}"


def test_core_and_the_root_package_import_nothing_else_of_linkvla():
    graph = source_graph()
    for module, deps in graph.items():
        if package_of(module) == "core":
            assert {package_of(d) for d in deps} <= {"core", None}, module
            assert "linkvla" not in deps, f"{module} imports the root package"
    root = ROOT / "linkvla" / "__init__.py"
    assert not {m for m in imports_of(root, "linkvla") if m.startswith("linkvla")}


def _module_of(name: str, graph: dict[str, set[str]]) -> str | None:
    """The module an imported name lives in: the name itself, or the module above `from module import name`."""
    if name in graph:
        return name
    parent = name.rsplit(".", 1)[0]
    return parent if parent in graph else None


def runtime_graph() -> dict[str, set[str]]:
    """module -> every name it imports when it runs (lazy imports included, type-checking ones left out)."""
    graph = {}
    for package, folder in PACKAGE_DIRS.items():
        for path in sorted(folder.rglob("*.py")):
            graph[module_name(package, path)] = runtime_imports_of(path, module_name(package, path))
    return graph


def torch_reached_from(module: str, graph: dict[str, set[str]]) -> list[str]:
    """The chain of imports by which `module` reaches torch, or [] when it never does."""
    seen, stack = {module}, [[module]]
    while stack:
        chain = stack.pop()
        for name in sorted(graph[chain[-1]]):
            if name == "torch" or name.startswith("torch."):
                return chain + [name]
            dep = _module_of(name, graph)
            if dep is not None and dep not in seen:
                seen.add(dep)
                stack.append(chain + [dep])
    return []


def torch_free_modules() -> list[str]:
    graph = source_graph()
    library = [m for m in graph if package_of(m) in TORCH_FREE]
    return sorted(library) + [SCRIPTS[s] for s in TORCH_FREE_SCRIPTS]


@pytest.mark.parametrize("module", torch_free_modules())
def test_what_the_vehicle_runs_never_imports_torch(module):
    chain = torch_reached_from(module, runtime_graph())
    assert not chain, f"{module} imports torch: {' -> '.join(chain)}"


def test_the_torch_check_follows_imports_into_other_modules():
    graph = {"linkvla.apps.run": {"linkvla.runtime.engine.Engine"}, "linkvla.runtime.engine": {"linkvla.export.model"},
             "linkvla.export.model": {"torch.nn"}}
    assert torch_reached_from("linkvla.apps.run", graph) == ["linkvla.apps.run", "linkvla.runtime.engine",
                                                             "linkvla.export.model", "torch.nn"]
    graph["linkvla.runtime.engine"] = set()
    assert torch_reached_from("linkvla.apps.run", graph) == []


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
             "linkvla.runtime.engine": {"linkvla.apps.run"},
             "linkvla.apps.run": {"linkvla.bridge.service"},
             "linkvla.apps.drive": {"linkvla.apps.run.deployment"},
             "linkvla.sim.scene": {"linkvla.core.codebook"}}
    found = violations(graph, entry_points={"linkvla.apps.run", "linkvla.apps.drive"})
    assert found == ["linkvla.apps.drive imports the entry point linkvla.apps.run.deployment: entry points wire "
                     "packages, nothing imports them",
                     "linkvla.core.codebook imports linkvla.runtime.engine: core may import only nothing of linkvla",
                     "linkvla.runtime.engine imports the entry point linkvla.apps.run: entry points wire packages, "
                     "nothing imports them"]
    assert floors({"core": set(), "runtime": {"core"}, "apps": {"runtime", "core"}}) == {"core": 0, "runtime": 1,
                                                                                         "apps": 2}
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


def drawn_floors(markdown: str) -> dict[str, int]:
    """package -> the floor its node's label names (`name["floor N · ..."]`) in the Layering picture."""
    block = re.search(r"#+ [^\n]*[Ll]ayering[^\n]*\n(?:.*?\n)*?```mermaid\n(.*?)```", markdown, re.S)
    return {name: int(n) for name, n in re.findall(r"(\w+)\[\"floor (\d+) ", block.group(1))}


@pytest.mark.parametrize("doc", PICTURES)
def test_the_docs_picture_puts_each_package_on_its_floor(doc):
    assert drawn_floors((ROOT / doc).read_text()) == floors()
