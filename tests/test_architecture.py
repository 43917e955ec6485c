"""The architecture rules of ``make lint`` have teeth; product files stay small; an extra is
imported only where its absence gives a message naming it.

The import-linter contracts in ``pyproject.toml`` are checked here against a copy of the
packages with one forbidden import added: if a contract were lost or loosened, ``make lint``
would still pass on a clean tree, but these tests would fail.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kestrel", "firmware_sim", "onboard", "ground", "harness")
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"
MAX_LINES = 600


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the five packages and pyproject.toml (lint-imports reads the current dir)."""
    root = tmp_path_factory.mktemp("tree")
    for package in PACKAGES:
        shutil.copytree(ROOT / package, root / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


def lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(LINT_IMPORTS), "--no-logo", "--no-cache"], cwd=root,
                          capture_output=True, text=True, timeout=120, check=False)


@contextmanager
def with_module(tree: Path, path: str, source: str) -> Iterator[Path]:
    """``tree`` with the module ``path`` added while the context lasts."""
    (tree / path).write_text(source)
    try:
        yield tree
    finally:
        (tree / path).unlink()


def test_contracts_hold_on_the_tree(tree: Path) -> None:
    proc = lint_imports(tree)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.parametrize(("importer", "imported", "message"), [
    ("onboard", "ground", "onboard is not allowed to import ground"),
    ("firmware_sim", "ground", "firmware_sim is not allowed to import ground"),
    ("ground", "firmware_sim", "ground is not allowed to import firmware_sim"),
    ("ground", "onboard", "ground is not allowed to import onboard"),
    ("kestrel", "ground", "kestrel is not allowed to import ground"),
    ("ground", "harness", "ground is not allowed to import harness"),
])
def test_a_forbidden_import_breaks_the_layers(tree: Path, importer: str, imported: str,
                                              message: str) -> None:
    # Inside a function: a function-local import counts like any other.
    source = f"def probe():\n    import {imported}\n    return {imported}\n"
    with with_module(tree, f"{importer}/_layer_probe.py", source):
        proc = lint_imports(tree)
    assert proc.returncode == 1
    assert message in proc.stdout
    assert f"{importer}._layer_probe -> {imported}" in proc.stdout


def test_harness_may_import_everything(tree: Path) -> None:
    source = "".join(f"import {package}\n" for package in PACKAGES if package != "harness")
    with with_module(tree, "harness/_layer_probe.py", source):
        proc = lint_imports(tree)
    assert proc.returncode == 0, proc.stdout


def test_an_import_cycle_breaks_the_acyclic_contract(tree: Path) -> None:
    # The second half of the cycle hides in a function, as a dodged cycle would.
    b_source = "def f():\n    from kestrel import _cycle_a\n"
    with with_module(tree, "kestrel/_cycle_a.py", "from kestrel import _cycle_b\n"), \
            with_module(tree, "kestrel/_cycle_b.py", b_source):
        proc = lint_imports(tree)
    assert proc.returncode == 1
    assert "No cycles are allowed in kestrel." in proc.stdout


def product_files() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (ROOT / package).rglob("*.py"))


def test_no_product_file_over_600_lines() -> None:
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p in product_files()
            if (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert not long, "split these files by job:\n" + "\n".join(long)


# import name -> the extra that installs it (pyproject.toml [project.optional-dependencies])
EXTRAS = {"tracktable_data": "ais", "MAVProxy": "mavproxy", "pomdp_py": "pomdp"}


def _catches_import_error(handler: ast.ExceptHandler) -> bool:
    caught = ast.unparse(handler.type) if handler.type is not None else ""
    return "ImportError" in caught or "ModuleNotFoundError" in caught


def _import_handlers(tree: ast.AST) -> dict[int, str]:
    """id of each node inside a ``try`` body -> the text of its ImportError handlers."""
    handlers: dict[int, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Try):
            text = " ".join(ast.unparse(h) for h in node.handlers if _catches_import_error(h))
            for stmt in node.body:
                for inner in ast.walk(stmt):
                    handlers[id(inner)] = handlers.get(id(inner), "") + " " + text
    return handlers


def unguarded_extra_imports(source: str) -> list[str]:
    """Imports of an extra's module that are not inside ``try: … except ImportError`` (or
    ``ModuleNotFoundError``) whose handler names that extra in quotes, so that a base install
    without the extra fails with a one-line message naming it rather than a traceback."""
    tree = ast.parse(source)
    handlers = _import_handlers(tree)
    found = []
    for node in ast.walk(tree):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        for name in names:
            extra = EXTRAS.get(name.split(".")[0])
            text = handlers.get(id(node), "")
            if extra and f"'{extra}'" not in text and f'"{extra}"' not in text:
                found.append(f"line {node.lineno}: import {name} (extra '{extra}')")
    return found


def test_extras_are_imported_only_behind_a_message_naming_them() -> None:
    bad = [f"{p.relative_to(ROOT)} {f}" for p in product_files()
           for f in unguarded_extra_imports(p.read_text())]
    assert not bad, "\n".join(bad)


def test_the_extras_check_tells_guarded_from_unguarded_imports() -> None:
    assert unguarded_extra_imports("def f():\n    import tracktable_data\n")
    assert unguarded_extra_imports("try:\n    import MAVProxy\nexcept ImportError:\n    pass\n")
    guarded = ("try:\n    import tracktable_data\nexcept ImportError as exc:\n"
               "    raise InputError(\"install the 'ais' extra\") from exc\n")
    assert not unguarded_extra_imports(guarded)
    assert unguarded_extra_imports(guarded.replace("tracktable_data", "MAVProxy"))
