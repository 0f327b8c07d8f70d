"""Test helper: a directory no file can be created in, for the read-only-output tests."""

from __future__ import annotations

from pathlib import Path

import pytest


def unwritable_dir() -> Path:
    """An existing directory no file can be created in, even as root (sysfs); skip where there is none."""
    d = Path("/sys/kernel")
    try:
        (d / "chip_probe").touch()
    except OSError:
        return d
    (d / "chip_probe").unlink()
    pytest.skip("no unwritable directory on this machine")
