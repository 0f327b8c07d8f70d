"""Run ``scripts/<script>`` in a subprocess from the repository root (the CLI tests' one helper)."""

from __future__ import annotations

import os
import subprocess
import sys

from chip import REPO_ROOT


def run_script(script: str, *overrides: str, full_error: bool = True) -> subprocess.CompletedProcess:
    """``python scripts/<script> <overrides>``; ``full_error``: HYDRA_FULL_ERROR=1 (tracebacks), else unset."""
    cmd = [sys.executable, str(REPO_ROOT / "scripts" / script), *overrides]
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=600)
