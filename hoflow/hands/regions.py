"""Where a hand touches what it holds: the contact regions (finger pads and palm) of a hand
model, as vertex indices, and the skinning weights behind any model of the interface.

Derived from the rest (flat) hand of any :class:`~hoflow.hands.base.HandModel` (built-in or
MANO) with one forward pass, from its geometry only:

* **palm frame**: finger direction ``d`` = wrist -> middle knuckle; lateral = index knuckle ->
  pinky knuckle made orthogonal to ``d``; the palm normal (the direction the palm faces) is
  ``lateral x d`` for a right hand, the opposite for a left one (the construction
  :class:`hoflow.synth.grasp_hand.GraspHand` uses);
* **finger pads**: vertices within ``pad_length`` (2.5 cm) of a fingertip vertex whose
  area-weighted normal faces the palm side (``n . palm_normal > 0.2``), the tip cap itself
  (within 8 mm of the tip vertex) whatever its normal; for the thumb, whose pad faces the
  fingers rather than the palm normal, the normal may instead face the index fingertip;
* **palm**: palm-facing vertices (``n . palm_normal > 0.5``) between the wrist and the
  knuckles along ``d`` and between the index and pinky knuckles (+- 1 cm) across it.

These are the regions a refinement pulls to the surface of a held object; a grasp synthesiser's
finger groups (every vertex a finger moves) are a different, larger set.
"""

from __future__ import annotations

import numpy as np
import torch

from hoflow.errors import InputError
from hoflow.hands.base import HandModel

__all__ = ["contact_regions", "skinning_weights", "palm_frame", "PAD_LENGTH"]

PAD_LENGTH = 0.025      # m, extent of a finger pad from its tip
_TIP_CAP = 0.008        # m, the whole tip cap counts as pad
_FINGERS = ("thumb", "index", "middle", "ring", "pinky")   # tip_vertex_ids order


def skinning_weights(hand: HandModel) -> torch.Tensor:
    """(V,16) linear-blend skinning weights of ``hand`` (rows sum to 1): the built-in hand's
    ``weights``, MANO's ``lbs_weights``. InputError for a model that has neither."""
    for name in ("weights", "lbs_weights"):
        w = getattr(hand, name, None)
        if isinstance(w, torch.Tensor) and w.dim() == 2 and w.shape[1] == 16:
            return w
    raise InputError(type(hand).__name__, "skinning weights", "a hand model with (V,16) "
                     "'weights' or 'lbs_weights' buffers (built-in or MANO)",
                     got="neither")


def _rest(hand: HandModel) -> tuple[np.ndarray, np.ndarray]:
    """Rest (flat, zero-pose) vertices (V,3) and joints (16,3), float64."""
    p = next(iter(hand.buffers())).device
    with torch.no_grad():
        out = hand(torch.zeros(1, 3, device=p), torch.zeros(1, 45, device=p),
                   torch.zeros(1, 3, device=p))
    return (out.vertices[0].double().cpu().numpy(), out.joints[0].double().cpu().numpy())


def palm_frame(joints: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(16,3) rest joints -> unit (finger_dir, lateral, palm_normal) (3,) each (see module)."""
    d = joints[4] - joints[0]
    d = d / np.linalg.norm(d)
    lat = joints[1] - joints[7]
    lat = lat - (lat @ d) * d
    lat = lat / np.linalg.norm(lat)
    n = np.cross(lat, d) * (1.0 if side == "right" else -1.0)
    return d, lat, n / np.linalg.norm(n)


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])   # area-weighted
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def contact_regions(hand: HandModel, pad_length: float = PAD_LENGTH) -> dict[str, np.ndarray]:
    """Vertex indices (sorted int64 arrays) of the contact regions of ``hand``: one entry per
    finger pad ('thumb', 'index', 'middle', 'ring', 'pinky'), 'palm', and 'all' (their union).
    ``pad_length``: metres from the fingertip vertex (see the module docstring)."""
    v, j = _rest(hand)
    f = hand.faces.detach().cpu().numpy()
    n = _vertex_normals(v, f)
    d, lat, palm_n = palm_frame(j, hand.side)
    tips = hand.tip_vertex_ids.detach().cpu().numpy()
    facing = n @ palm_n
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(_FINGERS):
        dist = np.linalg.norm(v - v[tips[i]], axis=1)
        ok = facing > 0.2
        if name == "thumb":
            to_index = v[tips[1]] - v
            to_index /= np.maximum(np.linalg.norm(to_index, axis=1, keepdims=True), 1e-12)
            ok |= (n * to_index).sum(1) > 0.3
        out[name] = np.flatnonzero((dist < _TIP_CAP) | ((dist < pad_length) & ok))
    along, across = (v - j[0]) @ d, (v - j[0]) @ lat
    knuckles = (j[[1, 4, 7, 10]] - j[0]) @ d
    lo, hi = sorted(((j[[1, 7]] - j[0]) @ lat).tolist())
    out["palm"] = np.flatnonzero((facing > 0.5) & (along > 0.005) & (along < knuckles.max())
                                 & (across > lo - 0.01) & (across < hi + 0.01))
    out["all"] = np.unique(np.concatenate([out[k] for k in (*_FINGERS, "palm")]))
    return {k: np.asarray(x, dtype=np.int64) for k, x in out.items()}
