"""``hoflow data``: dataset tools. Each subcommand lives with the code it drives:

* ``synth``   -> :mod:`hoflow.data.synth.cli`  (synthetic GraspXL-like sequences)
* ``prepare`` -> :mod:`hoflow.data.prepare`    (convert a dataset into a sharded store)
* ``inspect`` -> :mod:`hoflow.data.inspect`    (summarise a store or motion files)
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
    "synth": ("hoflow.data.synth.cli", "generate synthetic GraspXL-like manipulation sequences"),
    "prepare": ("hoflow.data.prepare", "convert a dataset once into a sharded memory-mapped store"),
    "inspect": ("hoflow.data.inspect", "summarise a data store or motion files"),
}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="<subcommand>")
    for name, (modname, help_line) in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name is None or not modname.startswith(e.name):
                raise
            mod = None
        p = sub.add_parser(name, help=help_line, description=help_line,
                           epilog=getattr(mod, "EXAMPLES", None),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        if mod is not None:
            mod.configure(p)
        p.set_defaults(_data_module=mod, _data_name=name)


def run(args: argparse.Namespace) -> int:
    mod = getattr(args, "_data_module", None)
    if getattr(args, "data_command", None) is None:
        print("usage: hoflow data {synth,prepare,inspect} ...  (see hoflow data --help)")
        return 2
    if mod is None:
        print(f"hoflow data {args._data_name}: not built yet")
        return 2
    return int(mod.run(args) or 0)
