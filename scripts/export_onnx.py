#!/usr/bin/env python
"""Export a policy to ONNX and check it against torch with onnxruntime:

    python scripts/export_onnx.py checkpoint=checkpoints/trashcan/policy.pt output=trashcan.onnx [verify=true]

A Stage-I expert (``chip.stage1``): the graph takes the observation groups (``proprio``, ``reference``,
``object``) and returns the deterministic action (29, joint order in the metadata); the observation normaliser
is inside (``chip.export.onnx``). A Stage-III (``chip.stage3``: π_φ) or Stage-II (``chip.stage2``: the prior)
checkpoint: the skill-token stack, ``proprio_history``, ``context``, ``guidance_weight``, ``temperature``,
``uniform`` → ``actions``, ``tokens``, ``logits`` (``chip.export.skill_token``). See docs/ecosystem.md. Errors
(missing/foreign checkpoint, an output it did not write) print one ``error:`` line.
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
            raise ValueError(
                f"field '{key}' is required: python scripts/export_onnx.py checkpoint=PATH output=FILE.onnx"
            )
    if args["verify"].lower() not in ("true", "false"):
        raise ValueError(f"field 'verify': expected true or false, got {args['verify']!r}")
    try:
        if not float(args["tolerance"]) > 0:
            raise ValueError
    except ValueError:
        raise ValueError(f"field 'tolerance': expected a number > 0, got {args['tolerance']!r}") from None
    return args


def is_skill_token(checkpoint: str) -> bool:
    """Whether ``checkpoint`` is a Stage-II/III checkpoint (else the Stage-I export reads it and reports)."""
    from chip.export.skill_token import SKILL_TOKEN_KINDS
    from chip.utils.checkpoint import written_kind

    return Path(checkpoint).is_file() and written_kind(checkpoint) in SKILL_TOKEN_KINDS


def export(args: dict[str, str]) -> tuple[Path, bool]:
    """Write the graph; print what it is. (output path, whether it is a skill-token graph)."""
    from chip.export.onnx import export_stage1, read_metadata
    from chip.export.skill_token import export_skill_token

    skill = is_skill_token(args["checkpoint"])
    print(f"[export] {args['checkpoint']} -> {args['output']} (torch.onnx, opset 18) ...", flush=True)
    out = (export_skill_token if skill else export_stage1)(args["checkpoint"], args["output"])
    meta = read_metadata(out)
    size = f"{out.stat().st_size / 1e6:.2f} MB"
    if skill:
        inputs = ", ".join(f"{i['name']} {tuple(i['shape'][1:]) if i['shape'] else '()'}" for i in meta["inputs"])
        print(
            f"[export] wrote {out} ({size}): inputs {inputs} -> actions (29), tokens, logits ({meta['n_codes']}); "
            f"{meta['token_head']}, iteration {meta['iteration']}, {meta['control_rate_hz']:g} Hz, "
            f"commit {meta['commit'][:12]}"
        )
    else:
        inputs = ", ".join(f"{i['name']} ({i['size']})" for i in meta["inputs"])
        print(
            f"[export] wrote {out} ({size}): inputs {inputs} -> actions (29); "
            f"expert {meta['expert']!r}, iteration {meta['iteration']}, {meta['control_rate_hz']:g} Hz, "
            f"commit {meta['commit'][:12]}"
        )
    return out, skill


def verify(args: dict[str, str], out: Path, skill: bool) -> int:
    """onnxruntime against torch on 256 random inputs; 1 (and one ``error:`` line) beyond the tolerance."""
    tol = float(args["tolerance"])
    if skill:
        from chip.export.skill_token import compare_with_torch, random_inputs
        from chip.policies.skill_token import SkillTokenPolicy

        policy = SkillTokenPolicy.from_checkpoint(args["checkpoint"], "cpu")
        r = compare_with_torch(out, policy, random_inputs(policy, 256))
        diff, bad = r["max_action_diff"], r["token_mismatches"]
        print(
            f"[export] onnxruntime vs torch on 256 random inputs x (guidance, temperature) in {{(0, 0), (2, 0), "
            f"(0, 1), (2, 0.05)}}: tokens equal {r['samples'] - bad}/{r['samples']}, max |Δaction| = {diff:.2e} "
            f"(tolerance {tol:g})"
        )
        if bad:
            print(
                f"error: {out}: onnxruntime and torch chose different tokens on {bad} of {r['samples']} inputs",
                file=sys.stderr,
            )
            return 1
    else:
        from chip.export.onnx import max_abs_difference, random_observations
        from chip.policies import Policy

        policy = Policy.from_checkpoint(args["checkpoint"], "cpu")
        diff = max_abs_difference(out, policy, random_observations(policy, 256))
        print(
            f"[export] onnxruntime vs torch on 256 random observations: max |Δaction| = {diff:.2e} (tolerance {tol:g})"
        )
    if not diff <= tol:
        print(f"error: {out}: onnxruntime and torch differ by {diff:.2e} > {tol:g}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str]) -> int:
    from chip.utils.checkpoint import CheckpointError, OutputExists, WriteFailed

    try:
        args = parse_args(argv)
        out, skill = export(args)
    except (ValueError, CheckpointError, OutputExists, WriteFailed, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args["verify"].lower() == "true":
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            print("[export] onnxruntime not installed (pip install -e '.[dev]'): graph not verified")
            return 0
        return verify(args, out, skill)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main(sys.argv[1:]))
