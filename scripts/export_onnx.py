#!/usr/bin/env python
"""Export a Stage-I expert to ONNX and check it against torch with onnxruntime:

    python scripts/export_onnx.py checkpoint=checkpoints/trashcan/policy.pt output=trashcan.onnx [verify=true]

The graph takes the observation groups (``proprio``, ``reference``, ``object``) and returns the deterministic
action (29, joint order in the metadata); the observation normaliser is inside. See ``chip.export.onnx`` and
docs/ecosystem.md. Errors (missing/foreign checkpoint, an output it did not write) print one ``error:`` line.
"""

from __future__ import annotations

import sys
from pathlib import Path

FIELDS = {"checkpoint": None, "output": None, "verify": "true", "tolerance": "1e-5"}


def parse_args(argv: list[str]) -> dict[str, str]:
    """``key=value`` arguments over ``FIELDS``; ValueError (one line) on anything else."""
    from chip.utils.config import key_value_args

    args = key_value_args(argv, FIELDS)
    for key in ("checkpoint", "output"):
        if not args[key]:
            raise ValueError(f"field '{key}' is required: python scripts/export_onnx.py checkpoint=PATH output=FILE.onnx")
    if args["verify"].lower() not in ("true", "false"):
        raise ValueError(f"field 'verify': expected true or false, got {args['verify']!r}")
    try:
        if not float(args["tolerance"]) > 0:
            raise ValueError
    except ValueError:
        raise ValueError(f"field 'tolerance': expected a number > 0, got {args['tolerance']!r}") from None
    return args


def main(argv: list[str]) -> int:
    from chip.utils.checkpoint import CheckpointError, OutputExists, WriteFailed

    try:
        args = parse_args(argv)
        from chip.export.onnx import export_stage1, max_abs_difference, random_observations, read_metadata
        from chip.policies import Policy

        print(f"[export] {args['checkpoint']} -> {args['output']} (torch.onnx, opset 18) ...", flush=True)
        out = export_stage1(args["checkpoint"], args["output"])
        meta = read_metadata(out)
        inputs = ", ".join(f"{i['name']} ({i['size']})" for i in meta["inputs"])
        print(f"[export] wrote {out} ({out.stat().st_size / 1e6:.2f} MB): inputs {inputs} -> actions (29); "
              f"expert {meta['expert']!r}, iteration {meta['iteration']}, {meta['control_rate_hz']:g} Hz, "
              f"commit {meta['commit'][:12]}")
    except (ValueError, CheckpointError, OutputExists, WriteFailed, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args["verify"].lower() == "true":
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            print("[export] onnxruntime not installed (pip install -e '.[dev]'): graph not verified")
            return 0
        policy = Policy.from_checkpoint(args["checkpoint"], "cpu")
        diff = max_abs_difference(out, policy, random_observations(policy, 256))
        tol = float(args["tolerance"])
        print(f"[export] onnxruntime vs torch on 256 random observations: max |Δaction| = {diff:.2e} (tolerance {tol:g})")
        if not diff <= tol:
            print(f"error: {out}: onnxruntime and torch differ by {diff:.2e} > {tol:g}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main(sys.argv[1:]))
