"""``hoflow data``: dataset tools, one module per subcommand:

* ``synth``   -> :mod:`hoflow.commands.data_synth`    (synthetic GraspXL-like sequences)
* ``prepare`` -> :mod:`hoflow.commands.data_prepare`  (convert a dataset into a sharded store)
* ``inspect`` -> :mod:`hoflow.commands.data_inspect`  (summarise a store or motion files)
"""

from __future__ import annotations

import argparse
import importlib

EXAMPLES = """examples:
  hoflow data synth --out data/synth --num-objects 50 --per-object 20 --seed 0
  hoflow data prepare --dataset synthetic --root data/synth --out data/store
  hoflow data prepare --dataset grab --root ~/datasets/GRAB --out data/grab_store
  hoflow data inspect data/store
"""

SUBCOMMANDS = {
    "synth": "generate synthetic GraspXL-like manipulation sequences",
    "prepare": "convert a dataset once into a sharded memory-mapped store",
    "inspect": "summarise a data store or motion files",
}


def _module(name: str):
    return importlib.import_module(f"hoflow.commands.data_{name}")


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="<subcommand>")
    for name, help_line in SUBCOMMANDS.items():
        mod = _module(name)
        p = sub.add_parser(name, help=help_line, description=help_line, epilog=mod.EXAMPLES,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.configure(p)


def run(args: argparse.Namespace) -> int:
    if args.data_command is None:
        print("usage: hoflow data {synth,prepare,inspect} ...  (see hoflow data --help)")
        return 2
    return int(_module(args.data_command).run(args) or 0)
