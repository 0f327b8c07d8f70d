#!/usr/bin/env python
"""Store the text embedding of every clip of a corpus in the clip (rewrites each .npz atomically).

python scripts/embed_text.py data/corpus        # needs: pip install -e '.[text]'
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("corpus", type=Path, help="directory of clip .npz files (searched recursively)")
    args = ap.parse_args(argv)
    from chip.motion.clip import MotionClip
    from chip.motion.text import TextEncoder

    files = sorted(args.corpus.rglob("*.npz"))
    if not files:
        print(f"error: no .npz clips under {args.corpus}", file=sys.stderr)
        return 1
    encoder = TextEncoder()
    clips = [MotionClip.load(f) for f in tqdm(files, desc="reading clips", unit="clip")]
    emb = encoder([c.text for c in clips])
    for f, c, e in tqdm(list(zip(files, clips, emb)), desc="writing", unit="clip"):
        c.replace(text_embedding=e if c.text.strip() else None).save(f)
    print(f"embedded {sum(bool(c.text.strip()) for c in clips)} of {len(clips)} clips in {args.corpus}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
