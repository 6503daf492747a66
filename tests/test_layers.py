"""The import graph holds the layers of trackleg_gym/layers.py.

Every module of the package is parsed with ``ast``; every import (module level
and inside functions and methods, plus ``importlib.import_module`` and gym
``entry_point`` strings whose module part is a literal) is an edge. No edge may
run from a layer to a higher one or a sibling, and the graph of modules has no
cycle. Imports under ``if TYPE_CHECKING:`` are annotations, never executed,
and are left out.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from trackleg_gym.layers import LAYERS, allowed, layer_of

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("trackleg_gym", "planners", "training", "trackleg_cli")
README = ROOT / "README.md"


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


MODULES = _modules()


def _known(name: str) -> str | None:
    """The longest prefix of ``name`` that is one of our modules."""
    parts = name.split(".")
    while parts:
        m = ".".join(parts)
        if m in MODULES:
            return m
        parts.pop()
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _string_module(node: ast.expr) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        s = node.value
    elif isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
        s = str(node.values[0].value)
    else:
        return None
    m = re.match(r"^([A-Za-z_][\w.]*)(:|$)", s)
    return m.group(1).rstrip(".") if m else None


def imports(module: str) -> list[tuple[str, int]]:
    """(imported module, line) for every import in ``module`` that names one of ours."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    out: list[tuple[str, int]] = []

    def add(name: str | None, line: int):
        k = _known(name) if name else None
        if k is not None and k != module:
            out.append((k, line))

    def visit(node: ast.AST):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for n in node.orelse:
                visit(n)
            return
        if isinstance(node, ast.Import):
            for a in node.names:
                add(a.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_pkg else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                pkg = ".".join(base + ([node.module] if node.module else []))
            else:
                pkg = node.module or ""
            for a in node.names:
                sub = f"{pkg}.{a.name}"
                add(sub if sub in MODULES else pkg, node.lineno)
        elif isinstance(node, ast.Call):
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if fname == "import_module" and node.args:
                add(_string_module(node.args[0]), node.lineno)
            for kw in node.keywords:
                if kw.arg in ("entry_point", "vector_entry_point"):
                    add(_string_module(kw.value), node.lineno)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


GRAPH = {m: imports(m) for m in MODULES}


def test_every_module_has_a_layer():
    missing = [m for m in MODULES if layer_of(m) is None]
    assert not missing, f"modules outside every layer of trackleg_gym/layers.py: {missing}"


def test_the_walker_sees_function_level_and_string_imports():
    # the walker itself: a lazy import inside a function and a gym entry point string are edges
    reg = {m for m, _ in GRAPH["trackleg_gym.envs.registration"]}
    assert "trackleg_gym.envs.base" in reg and "trackleg_gym.envs.vector" in reg
    cli = {m for m, _ in GRAPH["trackleg_gym.envs.cli"]}
    assert "trackleg_gym.envs.controllers" in cli  # imported inside load_policy
    assert not allowed("trackleg_gym.envs.cli", "training.policy")
    assert not allowed("planners.tasks", "trackleg_gym.envs.core")
    assert not allowed("trackleg_gym.sim.simulator", "planners.nlp")
    assert allowed("training.experts", "planners.nlp")


def test_no_import_runs_up_the_layers():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line} imports {t} "
           f"({layer_of(m).name} -> {layer_of(t).name})"
           for m, edges in GRAPH.items() for t, line in edges if not allowed(m, t)]
    assert not bad, "imports from a higher or sibling layer:\n" + "\n".join(bad)


def test_no_import_cycle():
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def dfs(m: str):
        state[m] = 1
        stack.append(m)
        for t, _ in GRAPH[m]:
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                dfs(t)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            dfs(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_layers_are_ordered_lowest_first():
    seen: set[str] = set()
    for lay in LAYERS:
        assert set(lay.below) <= seen, f"layer {lay.name} sits on a layer listed after it: {lay.below}"
        seen.add(lay.name)


def test_readme_layout_lists_the_layers_in_order():
    text = README.read_text()
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and not ln.startswith("| layer")]
    names = [ln.split("|")[1].strip().strip("`") for ln in rows]
    names = [n for n in names if n in {lay.name for lay in LAYERS}]
    assert names == [lay.name for lay in LAYERS], (
        "README's layout table does not list the layers of trackleg_gym/layers.py in order "
        f"(README: {names}); paste the table printed by `python -m trackleg_gym.layers`")
