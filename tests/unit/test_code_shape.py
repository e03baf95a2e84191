"""Functions fit on a screen, classes hold one job (issue 12): in markercli/ and sim/ no function body
is longer than 60 lines and no class longer than 300, unless a `# long: <why>` comment on the line
above its `def`/`class` (or its decorators) says why it must be. A function's body is counted from
its first statement after the docstring: a CLI command's option declarations are its signature."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_FUNCTION_LINES = 60
MAX_CLASS_LINES = 300


def oversized() -> list[str]:
    found = []
    for path in sorted([*ROOT.joinpath("markercli").rglob("*.py"), *ROOT.joinpath("sim").rglob("*.py")]):
        lines = path.read_text(encoding="utf-8").splitlines()
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                limit = MAX_FUNCTION_LINES
            elif isinstance(node, ast.ClassDef):
                limit = MAX_CLASS_LINES
            else:
                continue
            body = node.body[1:] if (len(node.body) > 1 and isinstance(node.body[0], ast.Expr)
                                     and isinstance(node.body[0].value, ast.Constant)) else node.body
            start = node.lineno if isinstance(node, ast.ClassDef) else body[0].lineno
            size = node.end_lineno - start + 1
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            above = lines[first - 2].strip() if first >= 2 else ""
            if size > limit and not above.startswith("# long:"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {size} lines (limit {limit})")
    return found


def test_no_oversized_function_or_class_without_a_reason():
    assert oversized() == []
