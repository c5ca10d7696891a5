"""The house's map holds: the import contract of ``pyproject.toml`` and code without history."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_import_contract_holds() -> None:
    """``lint-imports``: the layers (core < kinematics < control | hardware < service < recording
    < scene | api < headless | peers < studies < app), peers on the wire protocols only, and no mesh or web
    library in the control process's packages."""
    exe = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
    if not Path(exe).exists():
        pytest.fail("lint-imports is missing: install the test extra (pip install -e '.[test]')")
    out = subprocess.run([exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_code_carries_no_issue_numbers() -> None:
    """History (issue numbers) belongs in commit messages and docs, not in the package."""
    pat = re.compile(r"issues? ?#?[0-9]+", re.IGNORECASE)
    hits = [
        f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
        for p in sorted((ROOT / "workstation").rglob("*"))
        if p.is_file() and p.suffix in {".py", ".js", ".html", ".eds", ".md"}
        for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
        if pat.search(line)
    ]
    assert not hits, "\n".join(hits)


PACKAGES = (
    "core",
    "kinematics",
    "control",
    "hardware",
    "service",
    "recording",
    "scene",
    "api",
    "headless",
    "peers",
    "studies",
    "app",
)


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_names_its_public_face(package: str) -> None:
    """The ``__init__`` export table, its type-checking imports and the modules agree, and every
    exported name resolves; the docstring says in two lines what the package offers."""
    import ast
    import importlib

    path = ROOT / "workstation" / package / "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"))
    doc = ast.get_docstring(tree) or ""
    assert 1 <= len(doc.splitlines()) <= 2, doc
    table = next(n for n in tree.body if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "_EXPORTS")
    exports = ast.literal_eval(table.value)
    typed = {
        alias.name: node.module.rsplit(".", 1)[-1]
        for block in tree.body
        if isinstance(block, ast.If)
        for node in block.body
        if isinstance(node, ast.ImportFrom) and node.module
        for alias in node.names
    }
    assert typed == exports
    pkg = importlib.import_module(f"workstation.{package}")
    for name, module in exports.items():
        assert getattr(pkg, name) is getattr(importlib.import_module(f"workstation.{package}.{module}"), name)
    assert sorted(pkg.__all__) == sorted(exports)
