"""The package layout holds: ``envs`` imports nothing from ``mppn_jax``, no import circle in
either package, and each ``mppn_jax`` layer imports only the layers below it (docs/method.md
§11). Read from the source's import statements (every one, also those inside functions)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Lowest first; a module may import its own layer and those before it.
LAYERS = (
    ("errors", "_version", "fields"),
    ("core",),
    ("rl",),
    ("variation", "algorithms"),
    ("runner",),
    ("tools",),
    ("evolve", "cli_policies", "cli_args"),
    ("cli", "__init__", "__main__"),
)


def _modules(package):
    out = {}
    for folder, _, files in os.walk(os.path.join(ROOT, package)):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(folder, f)
                rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                out[rel.removesuffix(".__init__")] = path
    return out


def _imports(path, known):
    """The modules of ``known`` that the file at ``path`` imports, anywhere in it."""
    found = set()
    for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # "from a.b import c": the module a.b.c where it exists, else a name of a.b.
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known else node.module
                     for a in node.names]
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name:
                found.add(name)
    return found


def _graph(package):
    known = _modules(package)
    return {m: _imports(p, known) - {m} for m, p in known.items()}


def _cycle(graph):
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        state[m] = 2
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_envs_imports_nothing_from_mppn_jax():
    offenders = {m: sorted(i for i in _imports(p, _modules("mppn_jax")) if i.startswith("mppn_jax"))
                 for m, p in _modules("envs").items()}
    assert not {m: i for m, i in offenders.items() if i}


def test_importing_envs_loads_no_mppn_jax_and_no_env_module():
    code = ("import sys, envs, envs.gym; "
            "print(sorted(m for m in sys.modules if m.startswith('mppn_jax') or m in ('envs.ftn', 'envs.cargorobot', "
            "'mujoco', 'mujoco.mjx')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("package", ["envs", "mppn_jax"])
def test_no_import_circle(package):
    assert _cycle(_graph(package)) is None


def _layer(module):
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    for k, names in enumerate(LAYERS):
        if top in names:
            return k
    raise AssertionError(f"{module} is in no layer of tests/test_layout.py: add it")


def test_each_layer_imports_only_the_layers_below():
    graph = _graph("mppn_jax")
    upward = sorted((m, n) for m, deps in graph.items() for n in deps if _layer(n) > _layer(m))
    assert not upward, f"imports that run back up: {upward}"
