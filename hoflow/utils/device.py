"""Device names -> :class:`torch.device`, checked (``--device`` of every command)."""

from __future__ import annotations

import torch

from hoflow.errors import InputError


def resolve_device(device: str | torch.device | None) -> torch.device:
    """'auto' (or None) -> cuda if available else cpu; explicit names ('cpu', 'cuda',
    'cuda:N', 'mps') are validated: an unknown name or a missing CUDA device is an
    :class:`InputError` naming ``--device``."""
    if device is None or str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise InputError("--device", None, "'auto', 'cpu', 'cuda' or 'cuda:N'", got=repr(device))
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError("--device", None, "a CUDA device to exist", got="no CUDA available")
    if dev.type not in ("cpu", "cuda", "mps"):
        raise InputError("--device", None, "'auto', 'cpu', 'cuda' or 'cuda:N'", got=repr(device))
    return dev
