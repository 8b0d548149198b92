"""The house rules of dea_twin's layout (issue 20), read from the source with ``ast``:

- no import cycle between modules of dea_twin (an import inside a function counts: a
  lazy import that breaks a cycle at load time is still a cycle of the design);
- no module imports another module's private name (``from .x import _y``);
- dea_twin/model imports numpy, scipy, numba and the standard library only (never rclpy
  or another part of dea_twin).

The oracle is the source text itself, parsed by Python's own parser.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'dea_twin'


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix('')
    parts = list(rel.parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}


def _is_package(name: str) -> bool:
    return MODULES[name].name == '__init__.py'


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute name of the module an ``ImportFrom`` reads from."""
    if not node.level:
        return node.module or ''
    base = module.split('.')
    if not _is_package(module):
        base = base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return '.'.join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[str, str | None, int]]:
    """(imported module, imported name or None, line) of every import in a module."""
    tree = ast.parse(MODULES[module].read_text(), str(MODULES[module]))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            src = _resolve(module, node)
            for a in node.names:
                sub = f'{src}.{a.name}'
                if sub in MODULES:           # ``from . import kernels``: the module itself
                    out.append((sub, None, node.lineno))
                else:
                    out.append((src, a.name, node.lineno))
    return out


def _edges() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for m in MODULES:
        for target, _, _ in _imports(m):
            if target in MODULES and target != m:
                # a package's __init__ importing its own submodules is how a package
                # shows its API, not a dependency of the design
                if _is_package(m) and target.startswith(m + '.'):
                    continue
                graph[m].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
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


def test_the_checker_sees_a_cycle_and_a_private_import():
    graph = {'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}
    assert _cycles(graph) == [['a', 'b', 'c']]
    node = ast.parse('from ..model.kernels import _x').body[0]
    assert _resolve('dea_twin.ros.twin_node', node) == 'dea_twin.model.kernels'


def test_no_import_cycle():
    cycles = _cycles(_edges())
    assert not cycles, 'import cycles: ' + '; '.join(' <-> '.join(c) for c in cycles)


def test_no_private_name_of_another_module():
    bad = [f'{MODULES[m].relative_to(ROOT)}:{line} imports {name} from {src}'
           for m in MODULES for src, name, line in _imports(m)
           if name and name.startswith('_') and not name.startswith('__')
           and src.startswith('dea_twin') and src != m]
    assert not bad, '\n'.join(bad)


@pytest.mark.parametrize('module', sorted(m for m in MODULES if m.startswith('dea_twin.model')))
def test_model_imports_numerics_only(module):
    allowed = {'numpy', 'scipy', 'numba', 'dea_twin'}
    stdlib = set(sys.stdlib_module_names)
    bad = []
    for target, _, line in _imports(module):
        top = target.split('.')[0]
        if top == 'dea_twin' and not target.startswith('dea_twin.model'):
            bad.append(f'{line}: {target}')
        elif top not in allowed and top not in stdlib and top != '__future__':
            bad.append(f'{line}: {target}')
    assert not bad, f'{module} imports ' + ', '.join(bad)
