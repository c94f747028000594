"""MANO's published numbers and the numpy helpers the dataset loaders need (no torch).

* :data:`MANO_RIGHT_REST_J0` / :data:`MANO_REST_J0`: the rest wrist J0 of MANO with zero betas
  (datasets.md §2.7), the point MANO's ``transl`` refers to; the built-in hand is designed
  around the same J0 (:mod:`hoflow.hands.builtin_skeleton`).
* :data:`MANO_RIGHT_HANDS_MEAN` / :data:`MANO_LEFT_HANDS_MEAN`: MANO's mean finger pose (45,)
  axis-angle, what mean-relative poses (GraspXL, ``flat_hand_mean=False``) are relative to.
* :func:`load_mano_arrays`, :func:`mano_pca_basis`, :func:`expand_pca`, :func:`mano_rest_wrist`:
  the PCA hand-pose expansion and the shaped J0 (GRAB, DexYCB), from the official pickle.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hoflow.errors import InputError

__all__ = ["MANO_RIGHT_REST_J0", "MANO_REST_J0", "MANO_RIGHT_HANDS_MEAN", "MANO_LEFT_HANDS_MEAN",
           "load_mano_arrays", "mano_pca_basis", "mano_rest_wrist", "expand_pca"]

# Rest wrist J0 of MANO_RIGHT with zero betas (metres, float64).
MANO_RIGHT_REST_J0 = np.array([0.09566994, 0.00638343, 0.0061863])
# Per side, float32 as stored in motion files. The left template is the mirror image of the
# right one, so its J0 is the right J0 with x negated.
MANO_REST_J0 = {"right": MANO_RIGHT_REST_J0.astype(np.float32),
                "left": (MANO_RIGHT_REST_J0 * [-1, 1, 1]).astype(np.float32)}

# MANO_RIGHT hands_mean (datasets.md §2.7; GraspXL rsc/mano_double/right_pose_mean.txt).
MANO_RIGHT_HANDS_MEAN = np.array([
    0.11167872, -0.04289217, 0.41644184, 0.10881133, 0.06598568, 0.75622001, -0.09639297,
    0.09091566, 0.18845929, -0.11809504, -0.05094385, 0.5295845, -0.14369841, -0.0552417,
    0.70485714, -0.01918292, 0.09233685, 0.33791352, -0.45703298, 0.19628395, 0.62545753,
    -0.21465238, 0.06599829, 0.50689421, -0.36972436, 0.06034463, 0.07949023, -0.14186969,
    0.08585263, 0.63552826, -0.30334159, 0.05788098, 0.63138921, -0.17612089, 0.13209308,
    0.37335458, 0.85096428, -0.27692274, 0.09154807, -0.49983944, -0.02655647, -0.05288088,
    0.53555915, -0.04596104, 0.27735802], np.float64)
# The left mean is the right one with y and z of every joint negated (§2.7).
MANO_LEFT_HANDS_MEAN = (MANO_RIGHT_HANDS_MEAN.reshape(15, 3) * [1, -1, -1]).reshape(45)


def load_mano_arrays(side: str, mano_dir: str | os.PathLike | None = None,
                     needed_by: str = "this dataset") -> dict:
    """The MANO model arrays of ``side`` (hoflow.hands.mano_pickle.load_mano_data).

    Raises an InputError naming what is needed when no MANO folder is configured.
    """
    mano_dir = mano_dir or os.environ.get("HOFLOW_MANO_DIR")
    if not mano_dir:
        raise InputError(needed_by, "MANO model", "HOFLOW_MANO_DIR (or mano_dir=) pointing at a "
                         "folder with MANO_RIGHT.pkl / MANO_LEFT.pkl: its hands_components and "
                         "hands_mean are needed to expand PCA hand poses (mano.is.tue.mpg.de)",
                         got="not set")
    from hoflow.hands.mano_pickle import load_mano_data

    return load_mano_data(Path(mano_dir).expanduser() / f"MANO_{side.upper()}.pkl")


def mano_pca_basis(side: str, mano_dir: str | os.PathLike | None = None,
                   needed_by: str = "this dataset") -> tuple[np.ndarray, np.ndarray]:
    """(hands_components (45,45) rows = components, hands_mean (45,)) from the MANO pickle."""
    data = load_mano_arrays(side, mano_dir, needed_by)
    return np.asarray(data["hands_components"]), np.asarray(data["hands_mean"])


def mano_rest_wrist(data: dict, betas: np.ndarray) -> np.ndarray:
    """(3,) rest wrist J0 of the MANO hand shaped by ``betas`` (10,):
    ``J_regressor[0] @ (v_template + shapedirs @ betas)``."""
    v = np.asarray(data["v_template"]) + np.asarray(data["shapedirs"]) @ np.asarray(betas, np.float64)
    return (np.asarray(data["J_regressor"])[0] @ v).astype(np.float32)


def expand_pca(coeffs: np.ndarray, components: np.ndarray, mean: np.ndarray | None) -> np.ndarray:
    """(N,k) PCA coefficients -> (N,45) axis-angle = coeffs @ components[:k] (+ mean)."""
    k = coeffs.shape[1]
    full = coeffs.astype(np.float64) @ components[:k]
    return full + mean if mean is not None else full
