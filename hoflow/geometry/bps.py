"""Basis point set (BPS) encoding of an object point cloud: the paper's e_bps in R^4096.

The shipped basis ``hoflow/assets/bps_basis_4096.npz`` (key ``basis``, (4096,3) float32,
metres) holds 4096 points drawn **uniformly inside a ball of radius 0.15 m** centred at the
origin (the object frame), with ``numpy.random.default_rng(0)``: a Gaussian direction times a
radius ``0.15 * u^(1/3)``, u ~ U(0,1) (the density of a uniform ball). This follows common BPS
practice (Prokudin et al. 2019; GRAB/GOAL-style object encodings with a 0.15 m ball).
Regenerate it with::

    python -m hoflow.geometry.bps --write-asset

``bps_encode(points)`` gives, for every basis point, the Euclidean distance to its nearest
point of the cloud (scipy cKDTree over the cloud). The cloud must be expressed in the same
frame as the basis (object frame, metres; centre the object first if it is not).

To match another codebase, load its basis with :func:`load_basis` (``.npy`` (K,3) array, or
``.npz`` with the array under key ``basis``; another key can be named).
"""

from __future__ import annotations

import argparse
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from hoflow.errors import InputError

__all__ = ["generate_basis", "default_basis", "load_basis", "bps_encode", "BASIS_PATH",
           "BPS_RADIUS", "BPS_SIZE", "BPS_SEED"]

BPS_SIZE = 4096
BPS_RADIUS = 0.15
BPS_SEED = 0
BASIS_PATH = Path(__file__).resolve().parent.parent / "assets" / "bps_basis_4096.npz"


def generate_basis(n: int = BPS_SIZE, radius: float = BPS_RADIUS, seed: int = BPS_SEED
                   ) -> np.ndarray:
    """(n,3) float32 points uniform in the ball of ``radius`` metres (see module docstring)."""
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = radius * rng.uniform(0.0, 1.0, size=(n, 1)) ** (1.0 / 3.0)
    return (d * r).astype(np.float32)


def load_basis(path: str | Path, key: str = "basis") -> np.ndarray:
    """Load a (K,3) basis from ``.npy`` or ``.npz`` (array under ``key``) -> float32."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, None, "an existing .npy/.npz basis file")
    try:
        data = np.load(p, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any parse failure is a user-input problem
        raise InputError(p, None, "a readable .npy/.npz file", got=type(e).__name__) from e
    if isinstance(data, np.lib.npyio.NpzFile):
        if key not in data.files:
            raise InputError(p, key, "an array under this key", got=f"keys {data.files}")
        data = data[key]
    arr = np.asarray(data)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise InputError(p, key, "a (K, 3) array of basis points", got=arr.shape)
    if not np.isfinite(arr).all():
        raise InputError(p, key, "finite values", got="NaN/inf")
    return arr.astype(np.float32)


@lru_cache(maxsize=1)
def default_basis() -> np.ndarray:
    """The shipped 4096-point basis (read-only array)."""
    b = load_basis(BASIS_PATH)
    b.setflags(write=False)
    return b


def bps_encode(points, basis: np.ndarray | None = None) -> np.ndarray:
    """Distances from each basis point to the nearest cloud point.

    Args:
        points: (N,3) or (B,N,3) cloud(s), metres, in the basis frame.
        basis: (K,3); default the shipped 4096-point basis.
    Returns:
        (K,) or (B,K) float32 distances, metres.
    """
    b = default_basis() if basis is None else np.asarray(basis, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if p.ndim not in (2, 3) or p.shape[-1] != 3 or p.shape[-2] == 0:
        raise InputError("bps_encode", "points", "a non-empty (N, 3) or (B, N, 3) array",
                         got=p.shape)
    if not np.isfinite(p).all():
        raise InputError("bps_encode", "points", "finite values", got="NaN/inf")
    batch = p if p.ndim == 3 else p[None]
    out = np.stack([cKDTree(cloud).query(b, k=1)[0] for cloud in batch]).astype(np.float32)
    return out if p.ndim == 3 else out[0]


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="(Re)generate the shipped BPS basis file.")
    ap.add_argument("--write-asset", action="store_true", help=f"write {BASIS_PATH}")
    ap.add_argument("--out", default=None, help="write somewhere else instead")
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args(argv)
    if not (a.write_asset or a.out):
        ap.print_help()
        return 2
    from hoflow.utils.io import atomic_save_npz
    out = Path(a.out) if a.out else BASIS_PATH
    atomic_save_npz(out, {"basis": generate_basis(), "radius": np.float32(BPS_RADIUS),
                          "seed": np.int64(BPS_SEED)}, force=a.force or not a.out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
