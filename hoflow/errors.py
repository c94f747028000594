"""Errors that the CLI turns into one clear line and a non-zero exit (never a raw traceback).

Raise :class:`HoflowError` (or a subclass) for anything caused by the user's input: a missing
file, a malformed field, an unsupported option. Programming errors stay ordinary exceptions.
"""

from __future__ import annotations

import contextlib
from typing import Iterator


class HoflowError(Exception):
    """A user-facing error. ``str(err)`` is the one line the CLI prints."""

    exit_code = 2


class InputError(HoflowError):
    """Bad user input: names the file (or argument), the field, and what was expected.

    Example::

        raise InputError("mug.obj", "faces", "a non-empty (F, 3) triangle array", got="0 faces")
        # -> "mug.obj: faces: expected a non-empty (F, 3) triangle array, got 0 faces"
    """

    def __init__(self, source: object, field: str | None, expected: str, got: object = None):
        self.source, self.field, self.expected, self.got = str(source), field, expected, got
        where = self.source if not field else f"{self.source}: {field}"
        msg = f"{where}: expected {expected}"
        if got is not None:
            msg += f", got {got}"
        super().__init__(msg)


class OutputExistsError(HoflowError):
    """Refusing to overwrite something the user already has (pass ``--force``)."""

    def __init__(self, path: object):
        super().__init__(f"{path}: already exists; pass --force to overwrite it")


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, Slurm, Docker) turned into an interrupt, so the same clean-up runs as
    for Ctrl-C (atomic writes remove their temporary files); the CLI exits 143 for it."""


@contextlib.contextmanager
def stage(name: str) -> Iterator[None]:
    """Mark the enclosed block as stage ``name`` ('loading model', 'sampling', 'writing', ...).

    An exception leaving the block remembers the innermost stage it came from
    (:func:`stage_of`), so the CLI's one-line crash report can say where it happened."""
    try:
        yield
    except BaseException as e:
        if getattr(e, "_hoflow_stage", None) is None:
            with contextlib.suppress(AttributeError, TypeError):
                e._hoflow_stage = name
        raise


def stage_of(exc: BaseException) -> str | None:
    """The innermost :func:`stage` that ``exc`` propagated through, or None."""
    return getattr(exc, "_hoflow_stage", None)
