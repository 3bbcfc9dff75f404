"""The package's structure: short functions, and core/ and storage/ at the bottom of the import graph."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "navida_data"
MAX_LINES = 80


def _modules():
    for p in sorted(PACKAGE.rglob("*.py")):
        yield p, ast.parse(p.read_text(), str(p))


def test_no_function_is_over_80_lines():
    long = [f"{p.relative_to(PACKAGE.parent)}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)"
            for p, tree in _modules() for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.end_lineno - n.lineno + 1 > MAX_LINES]
    assert not long, long


def _imports(tree):
    """Every navida_data module a module imports, at any depth (lazy imports in functions too)."""
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            yield from (a.name for a in n.names if a.name.startswith("navida_data"))
        elif isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("navida_data") and n.level == 0:
            yield n.module
            yield from (f"{n.module}.{a.name}" for a in n.names)


BELOW = {"core": ("navida_data.core", "navida_data.errors"),
         "storage": ("navida_data.core", "navida_data.errors", "navida_data.storage")}
"""What each bottom folder may import from the package (beside the package's version)."""


def test_core_and_storage_import_nothing_above_them():
    bad = []
    for p, tree in _modules():
        rel = p.relative_to(PACKAGE)
        if rel.parts[0] not in BELOW:
            continue
        for name in _imports(tree):
            if name in ("navida_data", "navida_data.FORMAT_VERSION", "navida_data.__version__"):
                continue
            if not any(name == b or name.startswith(b + ".") for b in BELOW[rel.parts[0]]):
                bad.append(f"{rel}: {name}")
    assert not bad, bad
