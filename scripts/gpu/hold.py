#!/usr/bin/env python
"""The two commands of a GPU hold (issue 28; docs/pipeline.md, chip/pipeline/hold.py).

    python scripts/gpu/hold.py start              # on the host: one detached runner per expert, until the deadline
    python scripts/gpu/hold.py collect WAIT_S     # on the host: wait ≤ WAIT_S, pack the newest snapshots into $OUT
    python scripts/gpu/hold.py unpack DIR         # here: bring a collect's files into checkpoints/

``start`` reads env vars: EXPERTS (comma-separated; default: the plan's Stage-I steps, see below), HOLD_S (1800),
END_MARGIN_S (150), CORPUS (the host's corpus; its content hash is checked against CORPUS_SHA256 when given,
and against its own stats.json), HOLD_DIR (/tmp/chip_hold; ``$HOLD_DIR/t0`` written by the first call sets the hold's
start),
and passes the runner's own (CORPUS, RESTART, EVAL_RESERVE_S, NUM_ENVS, CHIP_COMMIT, ...) through. Without
EXPERTS, every Stage-I step of the plan is trained, except a committed policy without a resumable state that
RESTART does not name (the runner would skip it anyway); when the plan has no Stage-I step left (every expert
at goal or capped), its next step: ``stage2``, a Stage-III task or a baseline. STEPS (e.g. ``stage2``,
``navigation,relocation`` or ``baseline/tokenhsi-navigation,baseline/maskedmimic``: plan keys or runner names)
names Stage-II/III and baseline runners explicitly; a baseline runner trains only if the hold has its whole
budget left (the baselines have no resume; the runner says so in its log otherwise). ``collect`` reads NAMES: collect
only these runners (a
runner whose tar and parts did not fit an earlier call is named in that call's hold.log).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).absolute().parents[2]
sys.path.insert(0, str(REPO))

from chip.pipeline.hold import HoldConfig, collect, runner_name, start, unpack_hold  # noqa: E402
from chip.pipeline.manifest import MANIFEST_FILE, Manifest  # noqa: E402
from chip.pipeline.plan import plan  # noqa: E402


def _keys(var: str) -> tuple[str, ...]:
    return tuple(k for k in os.environ.get(var, "").replace(" ", ",").split(",") if k)


def default_experts() -> tuple[str, ...]:
    manifest = Manifest.load(REPO / "checkpoints" / MANIFEST_FILE)
    restart = _keys("RESTART")
    chosen = []
    steps = plan(manifest)[0]
    if steps and all(s.stage != 1 for s in steps):  # every expert at goal or capped: the next Stage-II/III step
        return (runner_name(steps[0].key),)
    for s in steps:
        if s.stage != 1:
            continue
        files = (manifest.get(1, s.name) or {}).get("files", {})
        if files.get("policy") and not files.get("state") and s.key not in restart:
            print(
                f"hold: {s.key} has a committed policy without a resumable state; not trained "
                f"(RESTART={s.key} starts it over)"
            )
            continue
        chosen.append(s.name)
    return tuple(chosen)


def main(argv: list[str]) -> int:
    env = os.environ.get
    hold_dir = Path(env("HOLD_DIR", "/tmp/chip_hold"))
    if argv[:1] == ["start"] and len(argv) == 1:
        try:
            experts = tuple(runner_name(k) for k in _keys("STEPS")) or _keys("EXPERTS") or default_experts()
        except ValueError as e:
            print(f"error: STEPS: {e}", file=sys.stderr)
            return 1
        corpus = env("CORPUS")
        cfg = HoldConfig(
            repo=REPO,
            hold_dir=hold_dir,
            experts=experts,
            hold_s=float(env("HOLD_S", "1800")),
            end_margin_s=float(env("END_MARGIN_S", "150")),
            corpus=Path(corpus) if corpus else None,
            corpus_hash=env("CORPUS_SHA256", ""),
        )
        try:
            info = start(cfg)
        except (RuntimeError, ValueError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        print(f"hold: corpus {cfg.corpus} {info['corpus_hash'] or '(not checked: no CORPUS)'}")
        for e, r in info["runners"].items():
            print(f"hold: {e} runner pid {r['pid']}, budget {r['budget_s']} s, snapshots in {r['out']}")
        return 0
    if argv[:1] == ["collect"] and len(argv) == 2:
        for line in collect(hold_dir, Path(env("OUT", "/tmp/out")), float(argv[1]), names=_keys("NAMES")):
            print(line)
        return 0
    if argv[:1] == ["unpack"] and len(argv) == 2:
        from chip.pipeline.results import print_unpack

        return print_unpack(unpack_hold, Path(argv[1]), REPO)
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
