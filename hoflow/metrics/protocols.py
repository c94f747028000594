"""The two named evaluation protocols. The sources disagree (see
``shared/reference/metrics.md``); each protocol fixes every choice, by name.

(The text-motion metrics of ``hoflow evaluate --evaluator`` -- R-precision, FID, MM-Dist,
Diversity, MultiModality, action accuracy -- have their own definition table, with units, in
:mod:`hoflow.evaluator.metrics`: they measure whether motion follows its prompt, not contact.)

``exact`` (the default; geometrically correct) vs ``latenthoi`` (reproduces the LatentHOI
evaluation code so numbers can sit next to published ones):

==================  ==================================  =====================================
choice              ``exact``                           ``latenthoi``
==================  ==================================  =====================================
frames              all                                 50: round(linspace(0, T-1, 50))
object mesh         repaired (hoflow.geometry.repair)   repaired, decimated to 1000 faces
penetrating vertex  signed distance < 0 (winding sign)  inside the object (winding number;
                                                        = the reference's ray parity on
                                                        closed meshes)
ID per frame        max depth of penetrating hand       same
                    vertices, cm
CR per frame        share of hand vertices with         share with *unsigned* distance
                    *signed* distance <= 4.5 mm         < 5 mm, and **0 on frames with no
                    (``contact_threshold``)             penetrating vertex**
IV per frame        exact volume of sealed hand ∩       5 mm surface-shell voxels of the
                    object (manifold3d boolean;         posed object inside the *open* hand
                    overlapping bodies united;          (trimesh ``voxelized`` + ``contains``),
                    non-manifold objects: boolean vs    m^3 -> cm^3 (x 1e6); only on
                    a 2 mm watertight proxy; last       penetrating frames. Saturates for deep
                    resort 1 mm filled voxels), cm^3;   penetration, 0 for an enclosed part
                    skipped only when provably 0
IV, ID / sequence   mean over penetrating frames        same (the reference ``_contact``
                    (0 if none)                         keys)
CR / sequence       mean over all frames                mean over penetrating frames
Phy                 share of frames with CR_r > 1 %     share of *moving* frames (object
                    or CR_l > 1 % (paper appendix);     vertices move > 1 cm on average
                    ``Phy_moving``: the same over       between evaluated frames) with
                    frames where the object moves       CR_l + CR_r > 2 %; NaN if nothing
                    faster than 6.25 cm/s               moves, and such sequences are
                                                        dropped from every dataset mean
IVU                 (IV_r+IV_l) / (CR_r M_r + CR_l      same formula (the reference code
                    M_l), M = posed open-hand area,     has none)
                    cm; per sequence and pooled on
                    the dataset means
SD                  ``SD_rms`` and ``SD_squared``       ``SD_rms``: mean pairwise Euclidean
                    both reported                       distance / sqrt(T V), frames [::10]
IV_hh, ID_hh        both hands only (NaN with one):     same computation (the reference has
(hand-hand)         IV_hh cm^3 = volume of sealed       none), on its 50 frames
                    right ∩ sealed left (boolean),
                    ID_hh cm = deepest vertex of either
                    hand inside the other; means over
                    interpenetrating frames (0 if none)
                    (:mod:`hoflow.metrics.hand_hand`)
==================  ==================================  =====================================

Decimation: the reference calls trimesh's ``simplify_quadratic_decimation(1000)`` (trimesh
3.x, quadric error). trimesh 5's replacement needs ``fast_simplification`` (not a dependency)
and manifold3d has no face-count decimation, so we use ``igl.decimate`` (shortest-edge
collapse to midpoints). The result is a different 1000-face approximation of the same
surface; numbers can differ slightly from the reference on coarse objects.

The 6.25 cm/s moving bar of ``exact`` is the reference's 1 cm between evaluated frames at
its typical spacing (GRAB: 160 frames at 20 fps, 50 evaluated -> 3.2 frames = 0.16 s apart).
"""

from __future__ import annotations

from dataclasses import dataclass

from hoflow.errors import InputError
from hoflow.geometry.contact import CONTACT_THRESHOLD

__all__ = ["Protocol", "PROTOCOLS", "get_protocol"]


@dataclass(frozen=True)
class Protocol:
    """Every choice a protocol makes (lengths in metres)."""

    name: str
    contact_threshold: float        # default CR threshold
    signed_contact: bool            # CR: signed d <= thr (True) or unsigned d < thr (False)
    gate_contact: bool              # CR forced to 0 on frames with no penetrating vertex
    volume: str                     # 'exact', 'latenthoi_shell' or 'none' (skip IV)
    volume_pitch: float             # voxel pitch: fallback (exact) or reference (latenthoi)
    num_frames: int | None          # frames evaluated per sequence (None = all)
    decimate_faces: int | None      # object decimation target (None = as given)
    cr_over_penetrating: bool       # sequence CR over penetrating frames (True) or all frames
    phy_rule: str                   # 'either_1pct' or 'sum_2pct'
    moving_displacement: float | None  # m between evaluated frames (latenthoi)
    moving_speed: float | None      # m/s (exact)
    drop_unmoving: bool             # drop sequences with NaN Phy from every dataset mean


PROTOCOLS: dict[str, Protocol] = {
    "exact": Protocol(
        name="exact", contact_threshold=CONTACT_THRESHOLD, signed_contact=True, gate_contact=False,
        volume="exact", volume_pitch=0.001, num_frames=None, decimate_faces=None,
        cr_over_penetrating=False, phy_rule="either_1pct", moving_displacement=None,
        moving_speed=0.0625, drop_unmoving=False),
    "latenthoi": Protocol(
        name="latenthoi", contact_threshold=0.005, signed_contact=False, gate_contact=True,
        volume="latenthoi_shell", volume_pitch=0.005, num_frames=50, decimate_faces=1000,
        cr_over_penetrating=True, phy_rule="sum_2pct", moving_displacement=0.01,
        moving_speed=None, drop_unmoving=True),
}


def get_protocol(protocol: "str | Protocol") -> Protocol:
    """Look a protocol up by name ('exact' or 'latenthoi'); a Protocol passes through."""
    if isinstance(protocol, Protocol):
        return protocol
    if protocol not in PROTOCOLS:
        raise InputError("metrics", "protocol", f"one of {sorted(PROTOCOLS)}", got=repr(protocol))
    return PROTOCOLS[protocol]
