"""The dependency direction of DESIGN.md: kust is pure; messages does not import kust."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "kust": {"zenoh", "msgpack", "mcap", "nodes", "messages"},
    "messages": {"kust", "nodes", "zenoh", "mcap"},
}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):  # function-level imports count too
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module.split(".")[0]


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_respect_the_dependency_direction(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no Python files"
    bad = [f"{p.relative_to(ROOT)}:{ln}: imports {mod}" for p in files for ln, mod in _imports(p) if mod in FORBIDDEN[package]]
    assert not bad, "\n".join(bad)
