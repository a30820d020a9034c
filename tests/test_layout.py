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
import subprocess
import sys
from pathlib import Path

import pytest

import wmr_symbolic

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
#: top-level modules outside the layers: the package itself and ``python -m``
UNLAYERED = {"__init__", "__main__"}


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
    """``pkg.engines.adp`` -> ``engines``; ``pkg.cli`` -> ``cli``; ``pkg`` or ``pkg.__main__`` -> None."""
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


# ------------------------------------------------------------------------- the caller's process
_IMPORT_PROBE = """
import logging, os, sys
env = dict(os.environ)
level = logging.getLogger("distributed.nanny").level
import wmr_symbolic, wmr_symbolic.cli
assert dict(os.environ) == env, sorted(set(os.environ.items()) ^ set(env.items()))
heavy = sorted(m for m in ("numpy", "casadi", "sympy", "matplotlib", "distributed")
               if m in sys.modules)
assert not heavy, heavy
from wmr_symbolic.studies import robustness, roa, simulate  # noqa: F401
assert dict(os.environ) == env, sorted(set(os.environ.items()) ^ set(env.items()))
assert "matplotlib.pyplot" not in sys.modules
assert logging.getLogger("distributed.nanny").level == level
print("ok")
"""


def test_importing_the_package_leaves_the_process_alone():
    """No environment variable, no heavy import, no pyplot and no logging level at import
    (the kernel pins are the ``wmr`` entry point's and the test suite's, not the library's)."""
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
    proc = subprocess.run([sys.executable, "-c", _IMPORT_PROBE], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


def test_the_wmr_entry_point_pins_the_kernels_before_numpy_loads():
    probe = ("import os, sys\nfrom wmr_symbolic.cli import main\n"
             "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
             "print(os.environ.get('OPENBLAS_CORETYPE'), 'numpy' in sys.modules)")
    env = {k: v for k, v in __import__("os").environ.items() if k != "OPENBLAS_CORETYPE"}
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.stdout.split()[-2:] == ["Haswell", "True"], proc.stdout + proc.stderr[-2000:]


def test_kernel_pins_are_set_only_where_absent_and_before_numpy():
    from wmr_symbolic.core.process import KERNEL_PINS, pin_kernels
    env = {"OPENBLAS_CORETYPE": "Zen"}
    added = pin_kernels(env)
    assert env["OPENBLAS_CORETYPE"] == "Zen" and set(added) == set(KERNEL_PINS) - {"OPENBLAS_CORETYPE"}
    assert pin_kernels() == {}          # NumPy is loaded in this process: os.environ untouched


def test_logger_level_is_restored():
    import logging

    from wmr_symbolic.core.process import logger_level
    log = logging.getLogger("wmr-test-logger")
    log.setLevel(logging.INFO)
    with pytest.raises(RuntimeError):
        with logger_level("wmr-test-logger", logging.ERROR):
            assert log.level == logging.ERROR
            raise RuntimeError
    assert log.level == logging.INFO


def test_no_module_of_the_first_layout_is_left():
    assert not (PACKAGE_ROOT / "_compat.py").exists()
    with pytest.raises(ModuleNotFoundError):
        __import__("wmr_symbolic.model")
