"""The layers, checked rather than hoped.

- Every import of the package, at module level or inside a function, read with ``ast``: the
  core (``forcelfd/*.py``) imports neither ``forcelfd.devices`` nor ``forcelfd.tasks`` nor the
  layers above it (``forcelfd.app``, ``forcelfd.commands``, ``forcelfd.bench``); ``devices/``
  and ``tasks/`` never import each other nor anything above the core; no import cycle anywhere.
- The core names no task: no string in its code is a registered task's name.
- The real-time path never imports the learning stack or matplotlib (a fresh interpreter).
"""

from __future__ import annotations

import ast
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# import name -> folder (pyproject.toml's package-dir)
PACKAGES = {"forcelfd": ROOT / "forcelfd", "forcelfd.devices": ROOT / "devices", "forcelfd.tasks": ROOT / "tasks"}
ABOVE_CORE = ("forcelfd.app", "forcelfd.commands", "forcelfd.bench")
PLUGINS = ("forcelfd.devices", "forcelfd.tasks")

REALTIME = [
    "forcelfd.robot",
    "forcelfd.ftcal",
    "forcelfd.filters",
    "forcelfd.payload",
    "forcelfd.teleop",
    "forcelfd.rendering",
    "forcelfd.safety",
    "forcelfd.clock",
    "forcelfd.loop",
    "forcelfd.session",
    "forcelfd.gmr",
    "forcelfd.policy",
    "forcelfd.multimap",
    "forcelfd.devices",
    "forcelfd.app.teach",
    "forcelfd.control",
    "forcelfd.registry",
    "forcelfd.task",
    "forcelfd.commands.teleop",
    "forcelfd.commands.inspect",
    "forcelfd.arbitration",
    "forcelfd.confidence",
    "forcelfd.learners",
    "forcelfd.teaching",
    "forcelfd.app.interactive",
    "forcelfd.commands.teach",
]
FORBIDDEN = ("hmmlearn", "sklearn", "matplotlib")

PROBE = """
import importlib, json, sys
mods = json.loads(sys.argv[1])
out = {}
for m in mods:
    importlib.import_module(m)
    out[m] = sorted(k for k in sys.modules if k.split('.')[0] in %r)
print(json.dumps(out))
""" % (FORBIDDEN,)


def _leaks(mods: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps(mods)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_realtime_modules_do_not_import_the_learning_stack():
    present = [m for m in REALTIME if importlib.util.find_spec(m) is not None]
    assert "forcelfd.loop" in present and "forcelfd.session" in present
    together = _leaks(present)
    if together[present[-1]]:
        # Something leaked: import each module alone to name the one that did.
        culprits = {m: _leaks([m])[m] for m in present}
        pytest.fail(f"real-time modules import the learning stack: { {m: v for m, v in culprits.items() if v} }")


@pytest.mark.parametrize("name", FORBIDDEN)
def test_the_probe_would_see_a_leak(name):
    """The check itself can fail: importing a forbidden package is reported."""
    if importlib.util.find_spec(name) is None:
        pytest.skip(f"{name} not installed")
    code = PROBE.replace("importlib.import_module(m)", "importlib.import_module(m); importlib.import_module(%r)" % name)
    out = subprocess.run([sys.executable, "-c", code, json.dumps(["forcelfd.errors"])], capture_output=True, text=True,
                         timeout=120)
    assert json.loads(out.stdout)["forcelfd.errors"] != []


# --------------------------------------------------------------------------- imports, read with ast


def _modules() -> dict[str, Path]:
    """Every module of the package: import name -> file."""
    out = {}
    for pkg, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([pkg, *parts])
            if pkg == "forcelfd" and parts and parts[0] in ("devices", "tasks"):
                continue  # (no such folders: the plug-ins live beside the package)
            out[name] = path
    return out


def _imports(name: str, path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports, anywhere in the file."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[: len(base) - node.level + 1]
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod + ":" + ",".join(a.name for a in node.names))  # "from . import x": maybe module x
    return found


def _expand(imports: set[str], mods) -> set[str]:
    """``"pkg:a,b"`` (from pkg import a, b) -> the submodules a, b where they are modules, and
    pkg itself only where some name is not (a submodule imports its package's ``__init__``
    only by Python's rule, which is no dependency of the submodule's own)."""
    out = set()
    for imp in imports:
        mod, _, names = imp.partition(":")
        subs = [f"{mod}.{n}" for n in names.split(",") if n] if names else []
        out.update(s for s in subs if s in mods)
        if not subs or any(s not in mods for s in subs):
            out.add(mod)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for name, path in mods.items():
        targets = set()
        for imp in _expand(_imports(name, path), mods):
            while imp and imp not in mods:  # forcelfd.tasks.world.SimArm -> forcelfd.tasks.world
                imp = imp.rpartition(".")[0]
            if imp and imp != name:
                targets.add(imp)
        graph[name] = targets
    return graph


def _layer(name: str) -> str:
    for prefix in ABOVE_CORE + PLUGINS:
        if name == prefix or name.startswith(prefix + "."):
            return prefix
    return "core"


def _within(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_import_reader_sees_imports_inside_functions(tmp_path):
    """The reader can fail: a relative import inside a function is resolved and reported."""
    f = tmp_path / "probe.py"
    f.write_text("def f():\n    from .tasks.world import SimArm\n    from ..devices import bus\n")
    assert {"forcelfd.tasks.world:SimArm", "devices:bus"} <= _imports("forcelfd.probe", f)
    g = _graph()
    assert "forcelfd.registry" in g["forcelfd.app.teach"]  # a module-level relative import
    assert "forcelfd.tasks.sensor_model" in g["forcelfd.app.teach"]  # one inside a method


def test_the_core_imports_no_plugin_and_nothing_above_it():
    bad = {m: sorted(t for t in ts if _within(t, PLUGINS + ABOVE_CORE))
           for m, ts in _graph().items() if _layer(m) == "core"}
    assert not {m: t for m, t in bad.items() if t}, "core modules import plug-ins or the layers above"


@pytest.mark.parametrize("plugin,other", [("forcelfd.devices", "forcelfd.tasks"), ("forcelfd.tasks", "forcelfd.devices")])
def test_plugins_import_only_the_core(plugin, other):
    bad = {m: sorted(t for t in ts if _within(t, (other,) + ABOVE_CORE))
           for m, ts in _graph().items() if _layer(m) == plugin}
    assert not {m: t for m, t in bad.items() if t}


def test_no_import_cycle():
    """Tarjan's strongly connected components over every import: none has two modules."""
    graph = _graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                cycles.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    for v in list(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_core_names_no_task():
    """No string constant in the core's code (docstrings aside) is a registered task's name."""
    from forcelfd.registry import task_names

    names = set(task_names())
    assert {"ball-in-box", "pouring"} <= names
    hits = []
    for name, path in _modules().items():
        if _layer(name) != "core":
            continue
        tree = ast.parse(path.read_text())
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        hits += [f"{name}:{n.lineno} {n.value!r}" for n in ast.walk(tree)
                 if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs
                 and n.value in names]
    assert not hits, f"the core names tasks: {hits}"
