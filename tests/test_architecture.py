"""The layering of the code, read from its imports (ast, nothing executed).

Every module of ``vmenv`` belongs to a layer (its folder); a module may import modules of its
own layer or of lower ones only, never a higher one.  Module-level and function-level imports
are both checked (a function-level import is still a dependency).  No import cycles among
modules, counting module-level imports (function-level imports exist to defer cost, and a
cycle through them is still reported by the layer rule when it crosses layers).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# lowest first; same rank: may import each other's modules
LAYERS = {
    "vmenv.errors": 0,
    "vmenv._version": 0,
    "vmenv.validate": 0,  # the argument validators (imports vmenv.errors only)
    "vmenv.kernels": 1,
    "vmenv.tissue": 2,
    "vmenv.geometry": 3,
    "vmenv.physics": 4,
    "vmenv.dynamics": 5,
    "vmenv.analysis": 6,
    "vmenv.data": 6,
    "vmenv.envs": 7,
    "vmenv.cli": 7,
    "vmenv._gym": 7,  # the registration of the envs (imports no vmenv module)
    "vmenv._compat": 8,  # the public surface: the package itself and its old names
    "vmenv.__main__": 8,
    "vmenv": 8,
}


def layer(module: str) -> int:
    parts = module.split(".")
    for cut in range(len(parts), 0, -1):
        name = ".".join(parts[:cut])
        if name in LAYERS:
            return LAYERS[name]
    raise KeyError(module)


def modules(package: str):
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        yield ".".join(parts), path, is_pkg


def imports(name: str, path: Path, is_pkg: bool, *, top_level_only=False):
    """Absolute names of the vmenv/calibration modules imported by one module."""
    tree = ast.parse(path.read_text())
    package = name if is_pkg else name.rsplit(".", 1)[0]
    nodes = tree.body if top_level_only else ast.walk(tree)
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if node.module or not node.level:  # `from .. import validate` imports vmenv.validate, not vmenv
                out.add(mod)
            for a in node.names:  # `from vmenv.physics import gauge` imports a module
                out.add(f"{mod}.{a.name}")
    return {m for m in out if m.split(".")[0] in ("vmenv", "calibration")}


ALL = {name: (path, is_pkg) for name, path, is_pkg in modules("vmenv")}


def _known(m):
    return m if m in ALL else None


def test_every_module_has_a_layer():
    for name in ALL:
        layer(name)


@pytest.mark.parametrize("name", sorted(ALL))
def test_no_module_imports_a_higher_layer(name):
    path, is_pkg = ALL[name]
    mine = layer(name)
    bad = sorted(m for m in imports(name, path, is_pkg) if _known(m) and layer(m) > mine)
    assert not bad, f"{name} (layer {mine}) imports higher layers: {bad}"


def _package(module: str) -> str:
    """vmenv.<subpackage> (or the top-level module vmenv.<name>): the unit that owns its
    private (underscore) names."""
    return ".".join(module.split(".")[:2])


def private_uses(name: str, path: Path, is_pkg: bool):
    """Underscore names of another package's module that this module imports
    (``from vmenv.dynamics.integrate import _Run``) or reads from an imported module
    (``stepper._velocity``).  Private modules (``vmenv._gym``) are modules, not names: the
    top-level ones are the vmenv package's own and shared inside it."""
    tree = ast.parse(path.read_text())
    package = name if is_pkg else name.rsplit(".", 1)[0]
    modules_by_alias, out = {}, set()

    def private(attr):
        return attr.startswith("_") and not attr.startswith("__")

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                mod = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("vmenv"):
                continue
            for a in node.names:
                full = f"{mod}.{a.name}"
                if full in ALL:
                    modules_by_alias[a.asname or a.name] = full
                elif private(a.name) and _package(mod) != _package(name):
                    out.add(full)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in ALL and a.asname:
                    modules_by_alias[a.asname] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and private(node.attr)
                and node.value.id in modules_by_alias):
            mod = modules_by_alias[node.value.id]
            if _package(mod) != _package(name):
                out.add(f"{mod}.{node.attr}")
    return out


@pytest.mark.parametrize("name", sorted(ALL))
def test_no_module_uses_another_packages_private_names(name):
    """Packages talk through public names (e.g. the envs hand topological events to
    vmenv.dynamics.events.TopologyEvents, not to integrate's private run state)."""
    bad = sorted(private_uses(name, *ALL[name]))
    assert not bad, f"{name} uses private names of other packages: {bad}"


def test_the_private_name_check_can_fail(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("from ..dynamics.integrate import _Run\nfrom ..kernels import stepper\nstepper._velocity\n"
                   "from .core import _readonly\n")
    assert private_uses("vmenv.envs.mod", src, False) == {"vmenv.dynamics.integrate._Run",
                                                          "vmenv.kernels.stepper._velocity"}


def test_vmenv_never_imports_calibration():
    bad = {name: sorted(m for m in imports(name, *ALL[name]) if m.startswith("calibration"))
           for name in ALL}
    assert not {k: v for k, v in bad.items() if v}


def test_no_import_cycles():
    graph = {name: {m for m in imports(name, *ALL[name], top_level_only=True) if _known(m) and m != name}
             for name in ALL}
    # a package's own __init__ importing its submodules is how a package exports: not a cycle
    for name, (_, is_pkg) in ALL.items():
        if is_pkg:
            for m in list(graph):
                if m.startswith(name + "."):
                    graph[m].discard(name)
    state, stack = {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(m):] + [m]))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_import_vmenv_does_not_load_gymnasium_and_registers_on_its_import():
    code = ("import sys, vmenv; assert 'gymnasium' not in sys.modules, 'gymnasium imported'; "
            "import gymnasium as gym; env = gym.make('vmenv/ShapeTarget-v0'); "
            "assert 'vmenv/Matching-v0' in gym.registry; print('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_the_flat_public_module_names_are_the_layer_modules():
    import vmenv
    import vmenv.io
    import vmenv.sphere
    from vmenv import data, tissue

    assert vmenv.io is data.io and vmenv.sphere is tissue.sphere
    assert vmenv.generate.spherical_voronoi is tissue.sphere.spherical_voronoi
    assert callable(vmenv.integrate)  # the function, not the module of the same name


@pytest.mark.parametrize("old, name", [("vmenv.model", "Dynamics"), ("vmenv.topology", "apply_t1"),
                                       ("vmenv.integrate", "METHODS"), ("vmenv.stiff", "rosenbrock_step")])
def test_old_module_paths_warn(old, name):
    import importlib

    module = importlib.import_module(old)
    with pytest.warns(DeprecationWarning, match=old.replace(".", r"\.")):
        getattr(module, name)
