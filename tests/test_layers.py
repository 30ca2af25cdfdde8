"""The import structure of pspm: no import cycles, and no lower layer importing a higher one.

Every module's imports are read with ``ast`` (function-level imports included, so a lazy import
counts like any other) and resolved to pspm's modules.  Two checks:

- no cycle between pspm's modules, nor between its parts (subpackages and top-level modules);
- every part imports only parts of its own layer or of a lower one, ``LAYERS`` below, the order
  each package's docstring states on its "May import" line.
"""
import ast
from pathlib import Path

import pytest

import pspm

SRC = Path(pspm.__file__).resolve().parent

#: the layers, lowest first: a part may import its own layer and the ones before it
LAYERS = (
    ("_version", "schema", "extras", "parse", "core", "bench_c"),   # foundation: nothing of pspm above
    ("dynamics", "network"),            # the robots, the operator, the walls; the channel
    ("haptics",),                       # the haptic device's integrator (dynamics)
    ("coupling",),                      # the coupling methods and their registry
    ("scenarios",),                     # configs (the methods' tables from the registry)
    ("sim",),                           # the simulator's drivers
    ("analysis",),                      # metrics of a Result
    ("sweep",),                         # many runs on Dask, maps as data
    ("plotting",),                      # the only importers of matplotlib
    ("runtime",),                       # the real-time driver over UDP
    ("dashboard",),                     # the live web page (runtime's snapshots)
    ("apps", "interop", "api", "runner", "comparison", "reproduce", "bench"),   # above runtime and dashboard
    ("cli", "__main__", "pspm"),        # the one parser tree; the package's facade (the public API, lazily)
)
RANK = {part: i for i, layer in enumerate(LAYERS) for part in layer}


def module_name(path):
    rel = path.relative_to(SRC).with_suffix("")
    parts = ["pspm", *rel.parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules():
    """{module name: path} of every module of pspm."""
    return {module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def imports_of(name, path, known):
    """The pspm modules that module ``name`` imports (anywhere in it, function bodies too)."""
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[:len(base) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            # ``from pspm.sim import engine``: the submodule, if it is one
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            if t == "pspm" or t.startswith("pspm."):
                while t not in known and "." in t:      # ``import pspm.sim.run.X``-like: its module
                    t = t.rsplit(".", 1)[0]
                if t != name:
                    out.add(t)
    return out


def import_graph():
    known = modules()
    return {name: imports_of(name, path, known) for name, path in known.items()}


def part(module):
    """The part a module belongs to: its subpackage or top-level module (``pspm`` for the package)."""
    bits = module.split(".")
    return bits[1] if len(bits) > 1 else "pspm"


def part_graph(graph):
    out = {}
    for a, bs in graph.items():
        out.setdefault(part(a), set()).update(part(b) for b in bs if part(b) != part(a))
    return out


def cycles(graph):
    """The strongly connected components of more than one node (Tarjan), sorted."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def upward(graph):
    """(importer, imported) module pairs where a lower layer imports a higher one."""
    bad = []
    for a, bs in sorted(graph.items()):
        for b in sorted(bs):
            if RANK[part(a)] < RANK[part(b)]:
                bad.append((a, b))
    return bad


def test_every_part_has_a_layer():
    parts = {part(m) for m in modules()}
    assert parts <= set(RANK), f"parts without a layer in LAYERS: {sorted(parts - set(RANK))}"


def test_no_import_cycles_between_modules():
    assert cycles(import_graph()) == []


def test_no_import_cycles_between_parts():
    assert cycles(part_graph(import_graph())) == []


def test_no_lower_layer_imports_a_higher_one():
    assert upward(import_graph()) == []


def test_runtime_never_imports_dashboard():
    g = import_graph()
    assert not [(a, b) for a, bs in g.items() for b in bs if part(a) == "runtime" and part(b) == "dashboard"]


def test_sim_mujoco_ve_does_not_import_sim_run():
    assert "pspm.sim.run" not in import_graph()["pspm.sim.mujoco_ve"]


@pytest.mark.parametrize("pkg", sorted(p for p in RANK if (SRC / p / "__init__.py").is_file()))
def test_each_package_says_what_it_may_import(pkg):
    doc = ast.get_docstring(ast.parse((SRC / pkg / "__init__.py").read_text())) or ""
    assert "may import" in doc.lower(), f"pspm.{pkg}: its docstring has no 'May import' line"


# the checks themselves: they must see a deliberately added upward import and a cycle
def test_the_checks_catch_an_added_upward_import(tmp_path):
    g = import_graph()
    g["pspm.core.pspm"] = g["pspm.core.pspm"] | {"pspm.sim.run"}
    assert ("pspm.core.pspm", "pspm.sim.run") in upward(g)
    assert cycles(part_graph(g))                       # sim imports core: now a cycle too
    g2 = import_graph()
    g2["pspm.runtime.side"] = g2["pspm.runtime.side"] | {"pspm.dashboard.launch"}
    assert ("pspm.runtime.side", "pspm.dashboard.launch") in upward(g2)


def test_the_parser_sees_function_level_and_relative_imports(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from pspm.sim import engine\n    from . import sibling\n")
    known = {"pspm.sim", "pspm.sim.engine", "pspm.core", "pspm.core.sibling", "pspm.core.m"}
    assert imports_of("pspm.core.m", p, known) == {"pspm.sim.engine", "pspm.core.sibling"}
