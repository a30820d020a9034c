"""The layers of the package, read from the imports of every module (ast, not grep).

Rules (docs/design.md):
- ``core`` imports nothing else of the package;
- ``engines`` import only core and engines: they know nothing about the robot;
- ``robot`` never imports studies or commands;
- ``studies`` never import commands;
- ``commands`` and ``cli`` call the studies (and core) only;
- no import cycle, counting imports inside functions too.
The checker is also run on small made-up trees, so that it is seen to fail.
"""

from __future__ import annotations

import ast
import importlib
import sys
import warnings
from pathlib import Path

import pytest

import wmr_symbolic
from wmr_symbolic import _compat

PACKAGE_ROOT = Path(wmr_symbolic.__file__).parent

#: layer -> the layers it may import (itself included)
ALLOWED = {
    "core": {"core"},
    "engines": {"core", "engines"},
    "robot": {"core", "engines", "robot"},
    "studies": {"core", "engines", "robot", "studies"},
    "commands": {"core", "studies", "commands"},
    "cli": {"core", "commands"},
}
#: top-level modules outside the layers: the package itself, ``python -m`` and the 0.1 aliases
UNLAYERED = {"__init__", "__main__", "_compat"}


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the package modules it imports (anywhere in its body), for the package at root."""
    pkg = root.name
    files = {_module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    graph = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:   # relative import: resolve against this module's package
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[:len(base) - node.level + 1]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # ``from a.b import c``: c is a module when a file a/b/c.py exists
                targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in files else stem
                           for a in node.names]
            else:
                continue
            deps.update(t for t in targets if t == pkg or t.startswith(pkg + "."))
        deps.discard(mod)
        graph[mod] = {d for d in deps if d in files}
    return graph


def layer_of(module: str) -> str | None:
    """``pkg.engines.adp`` -> ``engines``; ``pkg.cli`` -> ``cli``; ``pkg`` or ``pkg._compat`` -> None."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in UNLAYERED:
        return None
    if parts[1] not in ALLOWED:
        return "unknown"
    return parts[1]


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in sorted(graph.items()):
        src = layer_of(mod)
        if src == "unknown":
            bad.append(f"{mod}: not in any layer ({', '.join(ALLOWED)})")
            continue
        if src is None:
            continue
        for dep in sorted(deps):
            dst = layer_of(dep)
            if dst is not None and dst not in ALLOWED[src]:
                bad.append(f"{mod} ({src}) imports {dep} ({dst})")
    return bad


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


# ------------------------------------------------------------------------- the real package
@pytest.fixture(scope="module")
def graph():
    return import_graph(PACKAGE_ROOT)


def test_every_module_is_in_a_layer(graph):
    assert len(graph) > 30
    assert [m for m in graph if layer_of(m) == "unknown"] == []


def test_layer_rules_hold(graph):
    assert layer_violations(graph) == []


def test_no_import_cycles(graph):
    assert import_cycles(graph) == []


def test_commands_call_studies(graph):
    # every subcommand module reaches the work through a study, not through robot or engines
    cmds = [m for m in graph if m.startswith("wmr_symbolic.commands.")]
    assert len(cmds) == 8
    for m in cmds:
        assert any(d.startswith("wmr_symbolic.studies.") for d in graph[m]), m


# ------------------------------------------------------------------------- the checker itself
def _tree(tmp_path, files: dict[str, str]) -> Path:
    root = tmp_path / "pkg"
    for rel, text in {"__init__.py": "", **files}.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


def test_checker_sees_an_engine_importing_the_robot(tmp_path):
    root = _tree(tmp_path, {
        "core/__init__.py": "", "core/errors.py": "",
        "engines/__init__.py": "", "robot/__init__.py": "", "robot/model.py": "",
        # a function-level import counts as much as a top-level one
        "engines/adp.py": "import pkg.core.errors\ndef f():\n    from pkg.robot import model\n",
    })
    g = import_graph(root)
    assert g["pkg.engines.adp"] == {"pkg.core.errors", "pkg.robot.model"}
    assert layer_violations(g) == ["pkg.engines.adp (engines) imports pkg.robot.model (robot)"]


def test_checker_resolves_relative_imports_and_sees_a_cycle(tmp_path):
    root = _tree(tmp_path, {
        "robot/__init__.py": "",
        "robot/closedloop.py": "from .results import R\n",
        "robot/results.py": "def f():\n    from . import closedloop\n",
        "studies/__init__.py": "", "studies/x.py": "from ..robot import results\n",
        "misc.py": "",
    })
    g = import_graph(root)
    assert g["pkg.studies.x"] == {"pkg.robot.results"}
    assert import_cycles(g) == [["pkg.robot.closedloop", "pkg.robot.results"]]
    assert layer_violations(g) == ["pkg.misc: not in any layer "
                                   "(core, engines, robot, studies, commands, cli)"]


# ------------------------------------------------------------------------- the 0.1 aliases
@pytest.mark.parametrize("old", sorted(_compat.MOVED))
def test_old_module_paths_warn_and_hand_out_the_new_objects(old):
    targets = [importlib.import_module(f"wmr_symbolic.{t}") for t in _compat.MOVED[old]]
    sys.modules.pop(f"wmr_symbolic.{old}", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        alias = importlib.import_module(f"wmr_symbolic.{old}")
    assert [w.category for w in caught] == [DeprecationWarning]
    assert f"import from wmr_symbolic.{_compat.MOVED[old][0]}" in str(caught[0].message)
    assert caught[0].filename == __file__   # attributed to the importer, not to importlib
    # every public name defined by a part is reachable through the alias, as the same object
    for mod in targets:
        names = getattr(mod, "__all__", None) or [
            n for n in dir(mod) if not n.startswith("_")
            and getattr(getattr(mod, n), "__module__", None) == mod.__name__]
        assert names, mod.__name__
        for name in names:
            assert getattr(alias, name) is getattr(mod, name), (old, name)
    with pytest.raises(AttributeError, match="deprecated alias"):
        alias.no_such_name  # noqa: B018
