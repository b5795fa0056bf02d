"""Size limits of the package source that ruff cannot check: no module over MAX_FILE_LINES
lines and no function over MAX_FUNCTION_LINES lines (decorators excluded, docstring
included). ruff (``pyproject.toml``) checks the parameter count and the statement count.

KNOWN_LONG lists the functions that were over the limit when the limit was set; they are
waiting for a refactor by their owners. The test fails on any other function over the
limit, so the list can only shrink."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "jaxtrack"
MAX_FILE_LINES = 700
MAX_FUNCTION_LINES = 80
#: "path:qualified name" of functions over the limit when it was introduced.
KNOWN_LONG: set = set()
KNOWN_LONG_FILES: set = set()


def _functions(tree: ast.AST, prefix: str = ""):
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield f"{prefix}{node.name}", node
            yield from _functions(node, f"{prefix}{node.name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")


def _sources():
    for path in sorted(PACKAGE.rglob("*.py")):
        yield path.relative_to(PACKAGE).as_posix(), path.read_text()


def test_no_module_over_the_line_limit():
    long = {rel: text.count("\n") for rel, text in _sources()
            if text.count("\n") > MAX_FILE_LINES and rel not in KNOWN_LONG_FILES}
    assert not long, f"modules over {MAX_FILE_LINES} lines: {long}"


def test_no_function_over_the_line_limit():
    long = {}
    for rel, text in _sources():
        for name, node in _functions(ast.parse(text)):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES and f"{rel}:{name}" not in KNOWN_LONG:
                long[f"{rel}:{name}"] = n
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (split them): {long}"
