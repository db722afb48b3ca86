"""One-way imports, checked: the import-linter contracts of ``.importlinter`` (layers cli >
reports > studies > control > dynamics > argtypes; hardware on dynamics and control only;
interop independent; no module imports an alias; no import cycle inside a package), and no
module using another module's private names (docs/architecture.md)."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxuvms"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(dotted: str) -> bool:
    """Whether ``dotted`` (``jaxuvms.a.b``) names a module or package of the source tree."""
    path = ROOT.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_uses(source: str, importer: str, is_package: bool = False) -> list[tuple]:
    """``(imported module, private name, line)`` for every private name of another jaxuvms
    module that ``source`` (the module ``importer``, a package's ``__init__`` if ``is_package``)
    imports (``from m import _x``) or reads from an imported module (``m._x``, ``m`` bound by
    ``import jaxuvms.m as m`` or ``from p import m``)."""
    tree = ast.parse(source)
    package = (importer if is_package else importer.rpartition(".")[0]).split(".")
    modules, found = {}, []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("jaxuvms.") and alias.asname:
                    modules[alias.asname] = alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the importer's package, a level up per extra dot
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            if not (base == "jaxuvms" or base.startswith("jaxuvms.")):
                continue
            for alias in node.names:
                if _private(alias.name):
                    found.append((base, alias.name, node.lineno))
                elif _is_module(f"{base}.{alias.name}"):
                    modules[alias.asname or alias.name] = f"{base}.{alias.name}"
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in modules and _private(node.attr)):
            found.append((modules[node.value.id], node.attr, node.lineno))
    return [f for f in found if f[0] != importer]


def test_the_import_contracts_are_kept():
    """``lint-imports`` in a child process (import-linter writes to and closes the streams it
    is given, which must not be the test runner's)."""
    run = ("import sys; from importlinter.cli import lint_imports; "
           "sys.exit(lint_imports(config_filename=sys.argv[1], no_cache=True, no_logo=True))")
    proc = subprocess.run([sys.executable, "-c", run, str(ROOT / ".importlinter")], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout and "6 kept" in proc.stdout, proc.stdout


def test_no_module_uses_another_modules_private_names():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        uses = private_uses(path.read_text(), _module_name(path), path.name == "__init__.py")
        found += [f"{path.relative_to(ROOT)}:{line}: {imported}.{name}"
                  for imported, name, line in uses]
    assert not found, "\n".join(found)


@pytest.mark.parametrize("source, expected", [
    ("from jaxuvms.studies.sweep import _pad", [("jaxuvms.studies.sweep", "_pad", 1)]),
    ("from jaxuvms.dynamics import chain as ch\nch._cut(1, 2)",
     [("jaxuvms.dynamics.chain", "_cut", 2)]),
    ("import jaxuvms.studies.sweep as sweep\nsweep._RunFolder", [
        ("jaxuvms.studies.sweep", "_RunFolder", 2)]),
    ("from . import _checks", [("jaxuvms.studies", "_checks", 1)]),
    ("from jaxuvms.studies.sweep import run_sweep\nrun_sweep._cache", []),  # not a module
    ("from jaxuvms.studies import sweep\nsweep.__doc__", []),  # dunder names are public
    ("from numpy import _core", []),  # outside the package
])
def test_the_private_name_check_finds_each_form(source, expected):
    assert private_uses(source, "jaxuvms.studies.example") == expected
