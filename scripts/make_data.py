"""Generate CHIP's procedural G1 motion corpus (six groups) into data/corpus/.

    python scripts/make_data.py                 # default corpus (~10 min budget on 2 cores)
    python scripts/make_data.py --scale 4 --seed 1 --out data/corpus_big

Writes ``<out>/<category>/*.npz``, ``corpus.yaml``, ``stats.md`` / ``stats.json`` (data-statistics table)
and ``quality.json`` (per-clip quality metrics; clips failing them are regenerated or dropped, and counted).
The corpus is built in a hidden sibling directory and swapped in whole at the end: killed midway, ``--out``
keeps the previous corpus intact. Non-procedural sources of the existing ``corpus.yaml`` (e.g.
``real_locomotion`` from ``scripts/fetch_real_motions.py``) are kept, with their clip folders and yaml entries.
An ``--out`` holding other files a build did not write, or one that cannot be written, is refused with one line.
``.*.tmp`` and build leftovers of a killed earlier run are removed at the start.
Every usage error (a bad option value, an unknown option, an unquoted path with spaces) is one line ``error: ...``,
exit 1, before anything is built.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from chip.motion.procedural.corpus import build_corpus, stats_markdown
from chip.utils.checkpoint import OutputExists, WriteFailed, clean_stale_tmp


class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line ``error: …`` (exit 1), not the usage block and a second line."""

    def error(self, message: str):
        print(f"error: {message} (python scripts/make_data.py --help)", file=sys.stderr)
        sys.exit(1)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="data/corpus", help="output directory")
    ap.add_argument("--scale", type=float, default=1.0, help="multiplies every group's clip count")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    argv = sys.argv[1:] if argv is None else list(argv)
    args, extra = ap.parse_known_args(argv)
    if extra:
        i = argv.index(extra[0])
        prev = argv[i - 1] if i else ""
        out = prev[len("--out=") :] if prev.startswith("--out=") else prev if i > 1 and argv[i - 2] == "--out" else None
        if out is not None and not extra[0].startswith("-"):  # --out /data/my corpus
            ap.error(
                f"argument {extra[0]!r} is not an option; if it belongs to --out {out} (a path with spaces), "
                f"quote it: --out '{out} {' '.join(extra)}'"
            )
        ap.error(f"unrecognized arguments: {' '.join(extra)}")
    if not (math.isfinite(args.scale) and args.scale > 0):
        ap.error(f"--scale must be a finite number > 0, got {args.scale}")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    if args.seed < 0:
        ap.error(f"--seed must be >= 0, got {args.seed}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    t0 = time.time()
    try:
        removed = clean_stale_tmp(args.out, recursive=True)
        if removed:
            print(f"removed {len(removed)} partial file(s) of a killed earlier run")
        stats = build_corpus(args.out, scale=args.scale, seed=args.seed, workers=args.workers)
    except (OutputExists, WriteFailed) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    print(stats_markdown(stats))
    print(f"wrote {args.out}/ in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
