"""The package's shape: imports run one way (no cycle, lazy imports included), the env package stands alone.

The graph is read from the source (every ``import`` statement anywhere in a module: top level, inside
functions, under ``TYPE_CHECKING``), so a cycle hidden behind a lazy import is still a cycle.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: import name -> source folder (setup.cfg's package_dir)
PACKAGES = {"cfb_sb3": ROOT / "cfb_sb3", "windy_minigrid": ROOT / "envs"}


def _modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for name, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [name, *rel.parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _resolve(target: str, modules: dict[str, Path]) -> str | None:
    """The longest known module that ``target`` names (``a.b.c`` -> ``a.b`` if ``c`` is an attribute)."""
    parts = target.split(".")
    while parts:
        name = ".".join(parts)
        if name in modules:
            return name
        parts.pop()
    return None


def _import_graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, path in modules.items():
        is_package = path.name == "__init__.py"
        package = module if is_package else module.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join([*base, node.module] if node.module else base)
                else:
                    stem = node.module or ""
                # ``from pkg import sub`` imports the submodule ``pkg.sub`` when there is one
                targets = [f"{stem}.{alias.name}" for alias in node.names]
            for target in targets:
                resolved = _resolve(target, modules)
                if resolved is not None and resolved != module:
                    graph[module].add(resolved)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_sees_lazy_and_type_checking_imports():
    graph = _import_graph()
    # cfb_sb3/__init__ names its exports under TYPE_CHECKING only: the reader must see them
    assert "cfb_sb3.core.cmdp" in graph["cfb_sb3"]
    # a function-level import (the demonstrator is imported when a twin is built)
    assert "cfb_sb3.data.demonstrator" in graph["cfb_sb3.windy.twin"]


def test_a_planted_cycle_is_found():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_no_import_cycle_in_the_packages():
    cycles = _cycles(_import_graph())
    assert cycles == [], "import cycles (move the shared piece down a floor): " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_env_package_imports_nothing_from_cfb_sb3():
    graph = _import_graph()
    offending = {
        m: sorted(t for t in ts if t.startswith("cfb_sb3")) for m, ts in graph.items() if m.startswith("windy_minigrid")
    }
    assert {m: ts for m, ts in offending.items() if ts} == {}
    code = "import sys, windy_minigrid, gymnasium as gym; gym.make('WindyPickUpKey-v0').reset(seed=0); " + (
        "print(sorted(m for m in sys.modules if m.startswith('cfb_sb3')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_windy_minigrid_alone_exposes_the_physics_and_names_what_to_import():
    code = (
        "import gymnasium as gym, windy_minigrid\n"
        "env = gym.make('WindyPickUpKey-v0').unwrapped\n"
        "t = env.tabular_tables()\n"
        "print(t['next_state'].shape[0] == t['wind_probs'].shape[0] == len(t['state_labels']))\n"
        "try:\n    env.to_cmdp()\nexcept RuntimeError as e:\n    print('import cfb_sb3' in str(e))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "True"]


@pytest.mark.parametrize("module", ["cfb_sb3", "cfb_sb3.cli"])
def test_importing_the_package_stays_light(module):
    """``import cfb_sb3`` (and so ``cfb --help``) does not pull in torch, SB3 or pandas."""
    code = f"import sys, {module}; print(sorted({{'torch', 'stable_baselines3', 'pandas'}} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_top_level_exports_resolve():
    import cfb_sb3

    for name in cfb_sb3.__all__:
        assert getattr(cfb_sb3, name) is not None, name
    with pytest.raises(AttributeError, match="no_such_name"):
        cfb_sb3.no_such_name  # noqa: B018
