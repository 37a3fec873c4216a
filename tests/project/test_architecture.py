"""The import rules of docs/architecture.md, read from the source (AST, no import): a lower
layer never imports a higher one, the learner never imports the task, the JAX-free foundation
imports only itself, nothing imports the CLI, no import circle, no run-file name outside
parkour.common.runs, and no config dataclass with a ``validate()`` method."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "parkour"

def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted(SRC.rglob("*.py")):
        parts = f.relative_to(SRC).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "parkour"
        out[name] = f
    return out


MODULES = _modules()


def _deps(path: Path) -> set[str]:
    """Parkour modules imported anywhere in the file (function-level imports included)."""
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.ImportFrom) and node.module and (
                node.module == "parkour" or node.module.startswith("parkour.")):
            base = node.module.removeprefix("parkour").lstrip(".")
            for a in node.names:
                full = f"{base}.{a.name}" if base else a.name
                names.append(full if full in MODULES else (base or "parkour"))
        elif isinstance(node, ast.Import):
            names = [a.name.removeprefix("parkour").lstrip(".") or "parkour" for a in node.names
                     if a.name == "parkour" or a.name.startswith("parkour.")]
        deps.update(names)
    return deps


GRAPH = {m: _deps(p) - {m} for m, p in MODULES.items()}

FOUNDATION = {"common", "robot"}
"""Layer 0, JAX-free: importable by every layer and by the real-robot runtime."""
CORE = {"physics", "task", "ppo"}
"""Layer 1: the physics, the task on it (pure functions over pytrees) and the learner."""
LEARNER = "ppo"
"""PPO: knows the Env protocol only, never the task or the physics."""
APPLICATIONS = {"training", "evaluation", "ablation", "figures", "export", "play", "sim2sim",
                "deploy"}
"""Layer 2: what users run, built on the core."""
ENTRY = {"cli"}
"""Layer 3: the ``parkour`` command; nothing imports it."""
ROBOT_RUNTIME = "deploy"
"""Runs on the robot's computer without JAX or MuJoCo: imports only layer 0."""
CONFIGS = {m for m in MODULES
           if m.split(".")[0] in CORE - {LEARNER} and m.split(".")[-1].endswith("config")}
"""Every config dataclass of the task and its physics (JAX- and MuJoCo-free: layer 0)."""


def package(m: str) -> str:
    return m.split(".")[0]


def layer(m: str) -> int:
    """0 foundation (and the core's configs), 1 core, 2 applications, 3 the CLI."""
    if m == "parkour" or m in CONFIGS or package(m) in FOUNDATION:
        return 0
    if package(m) in CORE:
        return 1
    if package(m) in APPLICATIONS:
        return 2
    if package(m) in ENTRY:
        return 3
    raise AssertionError(f"parkour.{m} lies in no known layer's package")


def test_the_graph_is_read():
    assert "task.env" in GRAPH["evaluation.evaluate"] and "common.runs" in GRAPH["ppo.hostloop"]
    assert {"physics.config", "task.config", "task.dr_config"} <= CONFIGS


def test_every_module_lies_in_a_layer_package():
    """No module at the package root (besides ``parkour/__init__``) and no package the layer
    sets do not name: a new module's folder says its layer."""
    known = FOUNDATION | CORE | APPLICATIONS | ENTRY
    stray = sorted(m for m in MODULES if m != "parkour" and (package(m) not in known
                                                            or "." not in m and
                                                            not (SRC / m).is_dir()))
    assert not stray, f"modules outside the layer packages: {stray}"


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_no_lower_layer_imports_a_higher_one(module):
    bad = sorted(d for d in GRAPH[module] if layer(d) > layer(module))
    assert not bad, f"{module} (layer {layer(module)}) imports higher layers: {bad}"


def test_the_learner_never_imports_the_task():
    for m, deps in GRAPH.items():
        if m == LEARNER or m.startswith(LEARNER + "."):
            bad = sorted(d for d in deps if layer(d) == 1 and not d.startswith(LEARNER))
            assert not bad, f"{m} imports task modules {bad}"


def test_the_foundation_imports_only_itself():
    for m in MODULES:
        if layer(m) == 0:
            bad = sorted(d for d in GRAPH[m] if layer(d) != 0)
            assert not bad, f"{m} imports {bad}"


def test_the_robot_runtime_imports_only_the_foundation():
    for m in MODULES:
        if package(m) == ROBOT_RUNTIME:
            bad = sorted(d for d in GRAPH[m] if layer(d) != 0 and package(d) != ROBOT_RUNTIME)
            assert not bad, f"{m} imports {bad}"


def test_configs_import_without_jax_or_mujoco():
    """A run's whole config tree (TrainConfig and every config below it) loads in a fresh
    interpreter without JAX, MuJoCo, flax or numpy (what the AST rule above cannot see:
    third-party imports and package __init__ files)."""
    import subprocess
    import sys

    mods = ["parkour.training.config", "parkour.ppo.config",
            *(f"parkour.{m}" for m in sorted(CONFIGS))]
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
              "('jax', 'jaxlib', 'mujoco', 'flax', 'numpy'))\nprint(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_no_import_circle():
    def reach(a: str) -> set[str]:
        seen, todo = set(), [a]
        while todo:
            for b in GRAPH.get(todo.pop(), ()):
                if b not in seen:
                    seen.add(b)
                    todo.append(b)
        return seen

    circles = sorted({tuple(sorted((a, b))) for a in GRAPH for b in GRAPH[a]
                      if b in MODULES and a in reach(b) and not b.startswith(a + ".")
                      and not a.startswith(b + ".")})
    # a package's __init__ re-exporting its submodules is not a circle
    circles = [c for c in circles if not any((SRC / x).is_dir() for x in c)]
    assert not circles, f"import circles: {circles}"


RUN_FILES = {"config.json", "metrics.jsonl", "checkpoints", "policy.npz", "policy.json",
             "curves.png", "tb", "height_sweep", "velocity_sweep", "height_sweep.json",
             "velocity_sweep.json"}


def test_no_run_file_name_outside_runs():
    """Run-file names are parkour.common.runs' constants: no other module spells one as a string
    (docstrings may name them)."""
    found = []
    for m, path in MODULES.items():
        if m == "common.runs":
            continue
        tree = ast.parse(path.read_text())
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
                and n.body and isinstance(n.body[0], ast.Expr)
                and isinstance(n.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and id(node) not in docs and node.value in RUN_FILES):
                found.append(f"{m}: {node.value!r}")
    assert not found, found


MAX_FUNCTION_LINES = 80
"""The longest a function in src/parkour may be (def line to last line), so each reads in one
screen; split a longer one into named steps."""


def test_no_function_is_longer_than_the_bound():
    long = []
    for m, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1  # type: ignore[operator]
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{m}.{node.name}: {lines} lines")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def _is_dataclass(node: ast.ClassDef) -> bool:
    """Decorated with ``@dataclass`` / ``@dataclasses.dataclass`` (called or not)."""
    for d in node.decorator_list:
        f = d.func if isinstance(d, ast.Call) else d
        if (isinstance(f, ast.Name) and f.id == "dataclass") or (
                isinstance(f, ast.Attribute) and f.attr == "dataclass"):
            return True
    return False


def test_configs_check_themselves_on_construction():
    """The rule of parkour.common.checks: a config checks its values in ``__post_init__`` and
    a check needing outside context is a named function; no dataclass has a ``validate()``
    that a caller could forget."""
    found = []
    for m, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and _is_dataclass(node):
                found += [f"{m}.{node.name}.{f.name}" for f in node.body
                          if isinstance(f, ast.FunctionDef) and f.name == "validate"]
    assert not found, found
