"""Worker-process pools that leave Ctrl-C to the parent.

A terminal's Ctrl-C sends SIGINT to every process of the foreground group: without care each
'spawn' worker raises KeyboardInterrupt wherever it is (often while still importing torch)
and prints its own traceback. Here the workers ignore SIGINT from their first instruction, and
the parent, which does get the KeyboardInterrupt (SIGTERM too, once the CLI maps it to one),
terminates them and prints its one 'interrupted' line.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import threading
from multiprocessing.pool import Pool
from typing import Iterator


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def spawn_pool(workers: int) -> Iterator[Pool]:
    """A 'spawn' :class:`multiprocessing.pool.Pool` of ``workers`` processes that ignore
    SIGINT; terminated (SIGTERM to each worker) and joined when the block exits, however."""
    ctx = mp.get_context("spawn")
    main = threading.current_thread() is threading.main_thread()
    # An ignored signal stays ignored across exec, and Python installs its KeyboardInterrupt
    # handler only for a SIGINT left at the default: a worker interrupted while it is still
    # starting up (before any initializer could run) ignores it as well.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        pool = ctx.Pool(workers, initializer=_ignore_sigint)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    try:
        yield pool
    finally:
        pool.terminate()
        pool.join()
