"""The lint CI runs: ruff's rules from pyproject.toml (complexity included) and its formatter, on the whole tree."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREES = ["gideon_cd", "tests", "bench"]


def ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ruff", *args, *TREES], cwd=ROOT, capture_output=True, text=True)


def test_ruff_check_passes() -> None:
    run = ruff("check", "--no-cache", "--output-format", "concise")
    assert run.returncode == 0, run.stdout + run.stderr


def test_ruff_format_leaves_every_file_as_it_is() -> None:
    run = ruff("format", "--check", "--no-cache")
    assert run.returncode == 0, run.stdout + run.stderr


# --- limits ruff does not check: module and function length, one-way imports, private names -----------------

PACKAGE = ROOT / "gideon_cd"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 60
BASE = {"errors", "resources"}  # the one error family and the package data: below every layer
# What each layer may import of the package (DESIGN.md: layers know only what is below them);
# the layers on top (benchmark, service, up, commands) may import every one.
LAYERS = {
    "errors": set(),
    "resources": set(),
    "pddl": {"pddl"},
    "planners": {"pddl", "planners"},
    "data": {"pddl", "planners", "data"},
    "decoding": {"pddl", "planners", "decoding"},
    "lm": {"pddl", "planners", "data", "decoding", "lm"},
    "learning": {"pddl", "planners", "data", "decoding", "lm", "learning"},
}


def package_modules() -> list[tuple[str, ast.Module, str]]:
    """Every module under gideon_cd/: its path relative to it, its syntax tree and its text."""
    modules = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        modules.append((path.relative_to(PACKAGE).as_posix(), ast.parse(text, str(path)), text))
    return modules


def layer_of(relative: str) -> str:
    """The package a module belongs to (``lm`` for ``lm/planning.py``), or its own name at the top level."""
    return relative.split("/")[0].removesuffix(".py")


def package_imports(tree: ast.Module) -> list[tuple[int, str, list[str]]]:
    """(line, module, imported names) of every import of ``gideon_cd`` in ``tree``, lazy ones included."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module, [alias.name for alias in node.names]))
        elif isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name, []) for alias in node.names)
    return [(line, module, names) for line, module, names in found if module.split(".")[0] == "gideon_cd"]


def test_no_module_or_function_grows_past_the_limits() -> None:
    too_long = []
    for relative, tree, text in package_modules():
        lines = len(text.splitlines())
        if lines > MAX_MODULE_LINES:
            too_long.append(f"gideon_cd/{relative}: {lines} lines (at most {MAX_MODULE_LINES})")
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    where = f"gideon_cd/{relative}:{node.lineno}"
                    too_long.append(f"{where}: {node.name}() is {length} lines (at most {MAX_FUNCTION_LINES})")
    assert not too_long, "split by concept:\n" + "\n".join(too_long)


def test_each_layer_imports_only_the_layers_below_it() -> None:
    """``pddl`` imports nothing else of the package, ``planners`` only ``pddl`` (so the symbolic planners and the
    no-model walks never reach a model), ``data`` and ``decoding`` no prompts, training or model."""
    wrong = []
    for relative, tree, _ in package_modules():
        layer = layer_of(relative)
        if layer not in LAYERS:
            continue  # the layers on top
        allowed = LAYERS[layer] | (BASE if LAYERS[layer] else set())
        for line, module, _names in package_imports(tree):
            target = module.split(".")[1] if "." in module else "gideon_cd"
            if target.removesuffix(".py") not in allowed:
                wrong.append(f"gideon_cd/{relative}:{line}: {layer} imports {module}")
    assert not wrong, "imports go one way (DESIGN.md):\n" + "\n".join(wrong)


def test_no_private_name_is_imported_across_packages() -> None:
    crossing = []
    for relative, tree, _ in package_modules():
        for line, module, names in package_imports(tree):
            target = module.split(".")[1] if "." in module else "gideon_cd"
            private = [name for name in names if name.startswith("_") and not name.startswith("__")]
            private += [part for part in module.split(".") if part.startswith("_") and not part.startswith("__")]
            if target == layer_of(relative) or not private:
                continue
            crossing.extend(f"gideon_cd/{relative}:{line}: from {module} import {name}" for name in private)
    assert not crossing, "make it public where another package needs it:\n" + "\n".join(crossing)


def test_bench_scripts_run_against_the_installed_package() -> None:
    """No bench script edits its import path: each imports the installed gideon_cd and bench/common.py."""
    edits = []
    for script in sorted((ROOT / "bench").rglob("*.py")):
        for node in ast.walk(ast.parse(script.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Attribute)
                and node.attr == "path"
                and isinstance(node.value, ast.Name)
                and node.value.id == "sys"
            ):
                edits.append(f"{script.relative_to(ROOT)}:{node.lineno}: sys.path")
    assert not edits, "bench scripts import the installed package (bench/README.md):\n" + "\n".join(edits)
