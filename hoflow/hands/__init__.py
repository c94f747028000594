"""Hand models behind one interface: ``HandModel``.

>>> from hoflow.hands import load_hand
>>> hand = load_hand("builtin", side="right")          # no files needed
>>> hand = load_hand("mano", mano_dir="~/mano/models")  # official MANO_RIGHT.pkl / MANO_LEFT.pkl

``load_hand("auto")`` picks MANO when ``HOFLOW_MANO_DIR`` is set, else the built-in hand.
:func:`find_mano_file` / :func:`check_mano_files` say whether the MANO files are there without
importing torch (``hoflow generate`` checks them before it loads a model).
"""

from __future__ import annotations

import os

from hoflow.errors import InputError
from hoflow.hands.mano_files import MANO_HINT, check_mano_files, find_mano_file

__all__ = ["HandModel", "HandOutput", "MANO", "BuiltinHand", "load_hand", "JOINT_NAMES",
           "KEYPOINT_ORDER", "MANO_PARENTS", "find_mano_file", "check_mano_files"]
_BASE = ("HandModel", "HandOutput", "JOINT_NAMES", "KEYPOINT_ORDER", "MANO_PARENTS")


def __getattr__(name: str):
    # Lazy: importing hoflow.hands must not import torch nor need either implementation's data.
    if name in _BASE:
        from hoflow.hands import base
        return getattr(base, name)
    if name == "MANO":
        from hoflow.hands.mano import MANO
        return MANO
    if name == "BuiltinHand":
        from hoflow.hands.builtin import BuiltinHand
        return BuiltinHand
    raise AttributeError(name)


def load_hand(kind: str = "builtin", side: str = "right", mano_dir: str | None = None,
              **kwargs) -> HandModel:
    """Build a hand model.

    Args:
        kind: 'builtin', 'mano', or 'auto' (MANO if ``mano_dir`` / ``HOFLOW_MANO_DIR`` is set).
        side: 'right' or 'left'.
        mano_dir: folder holding ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (default
            ``$HOFLOW_MANO_DIR``).
        **kwargs: passed to the implementation (e.g. ``use_pca``, ``flat_hand_mean`` for MANO).
    """
    if side not in ("right", "left"):
        raise InputError("load_hand", "side", "'right' or 'left'", got=repr(side))
    mano_dir = mano_dir or os.environ.get("HOFLOW_MANO_DIR")
    if kind == "auto":
        kind = "mano" if mano_dir else "builtin"
    if kind == "builtin":
        from hoflow.hands.builtin import BuiltinHand
        return BuiltinHand(side=side, **kwargs)
    if kind == "mano":
        from hoflow.hands.mano import MANO
        if not mano_dir:
            raise InputError("--hand mano", "mano_dir", MANO_HINT)
        # hoflow's pose convention is absolute w.r.t. the flat hand (see hands/base.py), so
        # MANO defaults to flat_hand_mean=True here (smplx's own default is False).
        kwargs.setdefault("flat_hand_mean", True)
        return MANO.from_dir(mano_dir, side=side, **kwargs)
    raise InputError("load_hand", "kind", "'builtin', 'mano' or 'auto'", got=repr(kind))
