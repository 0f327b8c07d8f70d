"""One formatter (issue 32 §5): ``ruff format --check`` and ``ruff check`` over chip/, scripts/ and tests/ with the
settings of pyproject.toml (120 columns, E501 on) and the pinned ruff; ``# fmt: skip`` only for aligned tables."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PATHS = ("chip", "scripts", "tests")
MAX_FMT_SKIP = 20


def ruff(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "ruff", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def pinned_ruff() -> str:
    return re.search(r'"ruff==([^"]+)"', (ROOT / "pyproject.toml").read_text()).group(1)


def test_the_pinned_ruff_is_installed():
    got = ruff("--version").stdout.split()[-1]
    assert got == pinned_ruff(), f"ruff {got} installed, pyproject.toml pins {pinned_ruff()}: pip install -e '.[dev]'"


def test_the_code_is_formatted():
    r = ruff("format", "--check", *PATHS)
    assert r.returncode == 0, f"run `ruff format {' '.join(PATHS)}`:\n{r.stdout}{r.stderr}"


def test_the_linter_passes():
    r = ruff("check", *PATHS)
    assert r.returncode == 0, f"`ruff check {' '.join(PATHS)}`:\n{r.stdout}{r.stderr}"


def test_fmt_skip_is_rare():
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for d in PATHS
        for p in sorted((ROOT / d).rglob("*.py"))
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if "fmt: skip" in line and p.name != "test_style.py"
    ]
    assert len(hits) <= MAX_FMT_SKIP, f"{len(hits)} '# fmt: skip' (at most {MAX_FMT_SKIP}, tables only): {hits[:10]}"
