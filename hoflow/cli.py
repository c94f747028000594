"""The ``hoflow`` command.

Each subcommand lives in ``hoflow/commands/<name>.py`` (``-`` spelt ``_``; its one-line help
in :data:`COMMANDS`, so listing the commands imports none of them) and defines::

    EXAMPLES = "usage examples shown at the end of `hoflow <name> --help`"
    def configure(parser: argparse.ArgumentParser) -> None: ...   # add arguments
    def run(args: argparse.Namespace) -> int: ...                  # exit code

Modules are imported only when their command runs, so ``hoflow --help`` stays fast (no torch).
A command module only parses and checks its options and calls the library
(``hoflow generate`` -> :func:`hoflow.pipeline.outputs.write_outputs`, ``hoflow data prepare``
-> :func:`hoflow.data.prepare.prepare_store`, ...).

Exit codes and messages (never a raw traceback unless asked for):

* a :class:`hoflow.errors.HoflowError` (bad input) -> its one line on stderr, exit 2;
  a bad option value -> argparse's one line (``argument --steps: ...``), exit 2;
* any other exception -> one line (command, stage, exception type and message, and the path of
  the full traceback saved under ``$TMPDIR``), exit 1; ``--debug`` (before or after the
  command) or ``HOFLOW_DEBUG=1`` prints the traceback instead;
* Ctrl-C -> exit 130; SIGTERM is turned into the same interrupt (so atomic writes remove their
  temporary files) -> exit 143.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import tempfile
import time
import traceback
import warnings

from hoflow.version import __version__
from hoflow.errors import HoflowError, Terminated, stage_of

# name -> help line. The help text lives here (not in the module) so listing is import-free.
# Hyphenated names live in commands/<name with '_'>.py (evaluate-vae -> evaluate_vae.py).
COMMANDS: dict[str, str] = {
    "demo": "generate a motion on the embedded defaults and write a viewer page",
    "generate": "generate hand-object motion for your text prompt and object mesh",
    "view": "write a self-contained HTML viewer page for motion files",
    "render": "render a motion file to an mp4/gif video offscreen",
    "export": "export a motion file to animated glTF (.glb) or an OBJ sequence",
    "evaluate": "compute interaction / diversity metrics of motion files",
    "evaluate-vae": "Inter-VAE reconstruction metrics on a store split",
    "data": "dataset tools: synthesize, prepare a sharded store, inspect",
    "train": "train the Inter-VAE or the flow model",
    "encode": "encode a data store into latent tokens with a trained VAE",
    "sample": "sample from a trained model on a data store split",
    "bundle": "pack a flow checkpoint into a small inference-only one",
    "recipe": "run (or print, --dry-run) the paper's training + evaluation recipe end to end",
}

# old spellings -> the command that replaced them: one line naming it (exit 2), not a parse error
RENAMED = {("evaluate", "vae"): "evaluate-vae"}


def _load(name: str):
    return importlib.import_module(f"hoflow.commands.{name.replace('-', '_')}")


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad option in one line (not the whole usage block)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser(name: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="hoflow",
        description="hoflow: text- and mesh-conditioned 3D hand-object interaction motion.",
        epilog="examples:\n  hoflow demo\n  hoflow generate --text 'pick up the mug' "
        "--object mug.obj --num-samples 4\n  hoflow <command> --help",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hoflow {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="print full tracebacks (also HOFLOW_DEBUG=1; any position)")
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for cmd, help_line in COMMANDS.items():
        if cmd != name:
            sub.add_parser(cmd, help=help_line, add_help=False)
            continue
        mod = _load(cmd)
        p = sub.add_parser(cmd, help=help_line, description=help_line,
                           epilog=mod.EXAMPLES,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.configure(p)
    return parser


def _split_debug(argv: list[str]) -> tuple[list[str], bool]:
    """Remove every ``--debug`` before a ``--`` separator: it is accepted in any position."""
    end = argv.index("--") if "--" in argv else len(argv)
    rest = [a for a in argv[:end] if a != "--debug"]
    return rest + argv[end:], len(rest) < end


def _on_sigterm(signum, frame):
    raise Terminated()


def _save_traceback(command: str, exc: BaseException) -> str | None:
    """Write the traceback to ``$TMPDIR/hoflow-<command>-<time>-<pid>.traceback.txt``
    (atomically); return its path, or None if even that failed."""
    from hoflow.utils.io import atomic_write_text

    text = (f"hoflow {__version__} {command}\nargv: {sys.argv!r}\n\n"
            + "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    name = f"hoflow-{command}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.traceback.txt"
    try:
        return str(atomic_write_text(os.path.join(tempfile.gettempdir(), name), text))
    except Exception:  # noqa: BLE001 - the report must not fail because of the disk
        return None


def _crash_line(command: str, exc: BaseException, saved: str | None = None,
                debug: bool = False) -> str:
    """``hoflow CMD: unexpected error while STAGE: Type: message (traceback saved to ...)``."""
    where = stage_of(exc)
    msg = " ".join(str(exc).split()) or "(no message)"
    line = (f"hoflow {command}: unexpected error" + (f" while {where}" if where else "")
            + f": {type(exc).__name__}: {msg}")
    if debug:
        return line
    return line + (f" (traceback saved to {saved}; rerun with --debug to print it)" if saved
                   else " (rerun with --debug for the traceback)")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    argv, debug = _split_debug(argv)
    debug = debug or os.environ.get("HOFLOW_DEBUG", "").strip() not in ("", "0")
    old = None
    with contextlib.suppress(ValueError):  # not the main thread (embedded use): leave it be
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    shown = warnings.showwarning
    if not debug:  # a warning is one line too (not file:line plus the source line)
        warnings.showwarning = _one_line_warning
    try:
        return _main(argv, debug)
    finally:
        warnings.showwarning = shown
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    kind = "" if category is UserWarning else f" ({category.__name__})"
    text = " ".join(str(message).split())
    print(f"hoflow: warning{kind}: {text}", file=file or sys.stderr)


def _check_renamed(words: list[str]) -> None:
    """``words`` from the command name on: refuse an old spelling (:data:`RENAMED`)."""
    new = RENAMED.get(tuple(words[:2]))
    if new is not None:
        old = " ".join(words[:2])
        raise HoflowError(f"`hoflow {old}` is now `hoflow {new}` (same options; see "
                          f"`hoflow {new} --help`; to name a folder {words[1]!r}, pass "
                          f"./{words[1]})")


def _main(argv: list[str], debug: bool) -> int:
    name = next((a for a in argv if not a.startswith("-")), None)
    name = name if name in COMMANDS else None
    command = name or "hoflow"
    try:
        if name is not None:
            _check_renamed(argv[argv.index(name):])
        parser = build_parser(name)
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 0
        return int(_load(args.command).run(args) or 0)
    except HoflowError as e:
        if debug:
            traceback.print_exc()
        print(f"hoflow {command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt as e:
        if debug:
            traceback.print_exc()
        term = isinstance(e, Terminated)
        print(f"hoflow {command}: {'terminated (SIGTERM)' if term else 'interrupted'}",
              file=sys.stderr)
        return 143 if term else 130
    except BrokenPipeError:
        # the reader went away (`hoflow evaluate ... | head`): not an error of ours. Point
        # stdout at /dev/null so the interpreter's final flush does not fail again, and exit
        # as a process stopped by SIGPIPE would (128 + 13)
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - the CLI's promise: no raw traceback
        if debug:
            traceback.print_exc()
        saved = None if debug else _save_traceback(command, e)
        print(_crash_line(command, e, saved, debug), file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
