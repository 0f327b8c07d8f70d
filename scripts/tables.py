#!/usr/bin/env python
"""Render the paper's Tables 1–3 from eval reports: ``python scripts/tables.py [results_dir=docs/results/tables
output=docs/results/tables.md seeds=0,1,2 stage2=$STAGE2 iterations=1000 reason="no GPU hold yet"]``.

Reads ``<results_dir>/<run>_s<seed>.json`` (the JSON of ``scripts/eval.py``), writes the markdown (``output=-``:
stdout). The runs, their commands and the layout: ``chip.baselines.tables``. A user error is one line
``error: ...`` and exit 1; ``output`` is never a file this script did not write.
"""

import sys

from chip.baselines.tables import MARKER, render
from chip.utils.checkpoint import atomic_write_text
from chip.utils.config import ConfigError, key_value_args

DEFAULTS = {
    "results_dir": "docs/results/tables",
    "output": "docs/results/tables.md",
    "seeds": "0",
    "stage2": "$STAGE2",
    "iterations": "1000",
    "reason": "no GPU hold yet",
}


def main(argv: list[str]) -> None:
    from pathlib import Path

    try:
        args = key_value_args(argv, DEFAULTS)
        seeds = tuple(int(s) for s in args["seeds"].split(",") if s.strip())
        iterations = int(args["iterations"])
        if not seeds or iterations < 1:
            raise ValueError
    except ConfigError as e:
        sys.exit(f"error: {e}")
    except ValueError:
        sys.exit(
            f"error: seeds={args['seeds']!r} iterations={args['iterations']!r}: expected seeds=0,1,2 and "
            "iterations >= 1"
        )
    try:
        text = render(args["results_dir"], seeds, args["reason"], args["stage2"], iterations)
    except (ValueError, KeyError, OSError) as e:
        sys.exit(f"error: {e}")
    if args["output"] == "-":
        print(text)
        return
    out = Path(args["output"])
    if out.exists() and not out.read_text(errors="replace").startswith(MARKER):
        sys.exit(f"error: output {out} exists and was not written by scripts/tables.py; refusing to replace it")
    atomic_write_text(out, text + "\n")
    print(f"[tables] written to {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
