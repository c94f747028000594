"""Errors that the CLI turns into one clear line and a non-zero exit (never a raw traceback).

Raise :class:`HoflowError` (or a subclass) for anything caused by the user's input: a missing
file, a malformed field, an unsupported option. Programming errors stay ordinary exceptions.
"""

from __future__ import annotations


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
