"""``chip.utils.config.key_value_args``: the ``key=value`` argv parsing of the plain scripts (``export_onnx.py``,
``sim2sim.py``), with the error lines those scripts printed before it moved here (recorded from commit 433a66d)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from chip.utils.config import ConfigError, key_value_args

ROOT = Path(__file__).parents[1]
DEFAULTS = {"checkpoint": None, "output": None, "verify": "true"}


def script(name: str):
    """A script of ``scripts/`` as a module (its ``main`` not run)."""
    spec = importlib.util.spec_from_file_location(f"_script_{name}", ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_values_override_defaults_and_keep_everything_after_the_first_equals():
    args = key_value_args(["output=a=b.onnx", "checkpoint=", "verify=false", "verify=true"], DEFAULTS)
    assert args == {"checkpoint": "", "output": "a=b.onnx", "verify": "true"}  # empty value kept; last repeat wins
    assert key_value_args([], DEFAULTS) == DEFAULTS and DEFAULTS["output"] is None  # defaults untouched
    assert list(key_value_args(["verify=x", "output=o"], DEFAULTS)) == list(DEFAULTS)  # order of the defaults


@pytest.mark.parametrize("arg", ["out=a.onnx", "checkpoint", "=x", "Output=o"])
def test_unknown_or_bare_argument_is_one_line_naming_the_fields(arg):
    with pytest.raises(ConfigError) as e:
        key_value_args(["verify=true", arg], DEFAULTS)
    assert str(e.value) == f"argument {arg!r}: expected one of ['checkpoint=...', 'output=...', 'verify=...']"
    assert isinstance(e.value, ValueError)  # the scripts catch ValueError


def test_both_scripts_parse_with_it_and_keep_their_error_lines(monkeypatch):
    import chip.utils.config as config

    export, sim2sim = script("export_onnx"), script("sim2sim")
    calls = []
    monkeypatch.setattr(
        config, "key_value_args", lambda argv, fields: calls.append(list(fields)) or key_value_args(argv, fields)
    )
    with pytest.raises(ValueError) as e:
        export.parse_args(["checkpoint=c.pt", "out=a.onnx"])
    assert str(e.value) == (
        "argument 'out=a.onnx': expected one of ['checkpoint=...', 'output=...', 'verify=...', 'tolerance=...']"
    )
    with pytest.raises(ValueError) as e:
        sim2sim.parse_args(["x"])
    assert str(e.value) == (
        "argument 'x': expected one of ['checkpoints=...', 'clips=...', 'horizon_s=...', "
        "'corpus=...', 'out_dir=...', 'num_envs=...']"
    )
    assert export.parse_args(["checkpoint=a=b", "output=o.onnx"])["checkpoint"] == "a=b"
    assert sim2sim.parse_args(["clips=2", "clips=3"])["clips"] == "3"
    with pytest.raises(ValueError, match="field 'output' is required"):  # each script's own checks stay
        export.parse_args(["checkpoint=c.pt"])
    with pytest.raises(ValueError, match="field 'num_envs': expected an integer >= 1"):
        sim2sim.parse_args(["num_envs=0"])
    assert list(export.FIELDS) in calls and list(sim2sim.FIELDS) in calls  # one parser, no copy in a script
