"""Shared test helpers live in one support package (issue 14): no test module imports from a
conftest or from another test module, so a helper has one home and moving a test breaks none."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]


def _borrowed(module: str | None, level: int) -> bool:
    if level:  # a relative import reaches into the test folder itself
        return True
    parts = (module or "").split(".")
    return any(p == "conftest" or p.startswith("test_") for p in parts)


def test_no_test_module_imports_another_test_module_or_a_conftest() -> None:
    found = []
    for path in sorted(TESTS.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[tuple[str | None, int]] = []
            if isinstance(node, ast.ImportFrom):
                names.append((node.module, node.level))
            elif isinstance(node, ast.Import):
                names += [(a.name, 0) for a in node.names]
            for module, level in names:
                if _borrowed(module, level):
                    found.append(f"{path.relative_to(TESTS)}:{node.lineno}: "
                                 f"{'.' * level}{module or ''}")
    assert not found, "helpers imported from test modules (move them to tests/support):\n" + (
        "\n".join(found))
