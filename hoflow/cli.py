"""The ``hoflow`` command.

Each subcommand lives in ``hoflow/commands/<name>.py`` and defines::

    HELP = "one line for `hoflow --help`"
    EXAMPLES = "usage examples shown at the end of `hoflow <name> --help`"
    def configure(parser: argparse.ArgumentParser) -> None: ...   # add arguments
    def run(args: argparse.Namespace) -> int: ...                  # exit code

Modules are imported only when their command runs, so ``hoflow --help`` stays fast (no torch).
A :class:`hoflow.errors.HoflowError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hoflow import __version__
from hoflow.errors import HoflowError

# name -> help line. The help text lives here (not in the module) so listing is import-free.
COMMANDS: dict[str, str] = {
    "demo": "generate a motion on the embedded defaults and write a viewer page",
    "generate": "generate hand-object motion for your text prompt and object mesh",
    "view": "write a self-contained HTML viewer page for motion files",
    "render": "render a motion file to an mp4/gif video offscreen",
    "export": "export a motion file to animated glTF (.glb) or an OBJ sequence",
    "evaluate": "compute interaction / diversity / reconstruction metrics",
    "data": "dataset tools: synthesize, prepare a sharded store, inspect",
    "train": "train the Inter-VAE or the flow model",
    "encode": "encode a data store into latent tokens with a trained VAE",
    "sample": "sample from a trained model on a data store split",
}


def _load(name: str):
    try:
        return importlib.import_module(f"hoflow.commands.{name}")
    except ModuleNotFoundError as e:
        if e.name == f"hoflow.commands.{name}":
            return None
        raise


def build_parser(name: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hoflow",
        description="hoflow: text- and mesh-conditioned 3D hand-object interaction motion.",
        epilog="examples:\n  hoflow demo\n  hoflow generate --text 'pick up the mug' "
        "--object mug.obj --num-samples 4\n  hoflow <command> --help",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hoflow {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for cmd, help_line in COMMANDS.items():
        if cmd != name:
            sub.add_parser(cmd, help=help_line, add_help=False)
            continue
        mod = _load(cmd)
        p = sub.add_parser(cmd, help=help_line, description=help_line,
                           epilog=getattr(mod, "EXAMPLES", None),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        if mod is not None:
            mod.configure(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    name = next((a for a in argv if not a.startswith("-")), None)
    name = name if name in COMMANDS else None
    parser = build_parser(name)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    mod = _load(args.command)
    if mod is None:
        print(f"hoflow {args.command}: not built yet", file=sys.stderr)
        return 0 if args.command == "demo" else 2
    try:
        return int(mod.run(args) or 0)
    except HoflowError as e:
        print(f"hoflow {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"hoflow {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
