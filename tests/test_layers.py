"""The layers are contracts checked by import-linter, and the README says what they say."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def _layers() -> list[str]:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (layers,) = [c["layers"] for c in cfg["contracts"] if c["type"] == "layers"]
    return layers


def _lint(root: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(root / "src"))
    return subprocess.run([str(LINT), "--no-cache", str(root / "pyproject.toml")], cwd=root,
                          env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def tree_copy(tmp_path_factory) -> Path:
    dst = tmp_path_factory.mktemp("layers")
    shutil.copytree(ROOT / "src" / "palpsim", dst / "src" / "palpsim",
                    ignore=shutil.ignore_patterns("__pycache__", "static"))
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    return dst


def test_the_tree_keeps_its_contracts():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


@pytest.mark.parametrize("module, upward", [
    ("plant/hifi.py", "from ..simulate import run as _r  # noqa"),      # physics -> runner
    ("control/dob.py", "from ..device import contract as _c  # noqa"),  # control -> device
    ("runtime/loop.py", "from ..device import sim as _s  # noqa"),      # runtime -> a device
    ("tissue/kernel.py", "from ..control import dob as _d  # noqa"),    # siblings
])
def test_a_new_upward_import_breaks_the_contracts(tree_copy, module, upward):
    path = tree_copy / "src" / "palpsim" / module
    original = path.read_text()
    try:
        path.write_text(original + "\n\ndef _late():\n    " + upward + "\n")
        r = _lint(tree_copy)
    finally:
        path.write_text(original)
    assert r.returncode != 0 and "BROKEN" in r.stdout, r.stdout


def test_readme_layers_paragraph_is_the_contract():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- layers -->\n```\n(.*?)```", text, re.S)
    assert block, "README.md has no '<!-- layers -->' block"
    lines = [ln.split("#")[0].strip() for ln in block.group(1).splitlines()]
    assert [ln for ln in lines if ln] == _layers()


def test_every_module_of_palpsim_is_in_a_layer():
    """A new top-level module or package cannot escape the contract by not being listed."""
    listed = {name.strip() for line in _layers() for name in line.split("|")}
    pkg = ROOT / "src" / "palpsim"
    present = {p.stem for p in pkg.glob("*.py") if p.name != "__init__.py"}
    present |= {p.name for p in pkg.iterdir() if (p / "__init__.py").is_file()}
    assert present == listed, (sorted(present - listed), sorted(listed - present))


def test_the_ten_longest_functions_are_short_or_say_why():
    """Each of the ten longest functions is under 60 lines, or the comment above it says
    why it is not ('Longer than 60 lines ...')."""
    import ast

    found = []
    for p in (ROOT / "src" / "palpsim").rglob("*.py"):
        lines = p.read_text().splitlines()
        for n in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([n.lineno] + [d.lineno for d in n.decorator_list])
                above = "\n".join(lines[max(0, first - 6):first - 1])
                found.append((n.end_lineno - n.lineno + 1, f"{p.name}:{n.name}",
                              "Longer than 60 lines" in above))
    longest = sorted(found, reverse=True)[:10]
    assert [f for f in longest if f[0] >= 60 and not f[2]] == []
