"""SIGINT before a stage installs its own handlers (imports, setup, an eval's rollout): one line and exit 130.

An interrupt that lands inside an import can surface as another exception (numpy's import turns it into a
``RecursionError``), so the guard records that SIGINT arrived and treats whatever exception follows as the
interrupt. A process that inherited SIGINT ignored (a background start) keeps ignoring it: the guard installs its
handler only over Python's default one. ``HYDRA_FULL_ERROR=1`` re-raises, as for every other user error.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def sigint_is_one_line(what_was_lost: str) -> Iterator[None]:
    """Run the block; a SIGINT during it prints ``error: interrupted (SIGINT); <what_was_lost>`` and exits 130."""
    arrived = []

    def on_sigint(signum, frame):
        arrived.append(signum)
        raise KeyboardInterrupt

    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    except BaseException as e:
        interrupted = isinstance(e, KeyboardInterrupt) or (arrived and not isinstance(e, SystemExit))
        if not interrupted or os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        for bar in list(getattr(getattr(sys.modules.get("tqdm"), "tqdm", None), "_instances", ())):
            bar.close()  # an open progress bar ends its line first: the error is a line of its own
        print(f"error: interrupted (SIGINT); {what_was_lost}", file=sys.stderr)
        sys.exit(130)
