"""The two named evaluation protocols. The sources disagree (see
``shared/reference/metrics.md``); each protocol fixes every choice, by name.

=========================  ===========================================  ==============================================
choice                     ``exact`` (default: geometrically correct)   ``latenthoi`` (reproduces the LatentHOI code)
=========================  ===========================================  ==============================================
frames evaluated           all frames                                   50 evenly spaced: round(linspace(0, T-1, 50))
object mesh                as given                                     decimated to 1000 faces (igl.decimate, see
                                                                        below), normals fixed
penetrating vertex         signed distance < 0 (winding-number sign)    inside the object (winding number; the
                                                                        reference's one-ray parity agrees on
                                                                        closed meshes)
ID (per frame)             max depth of penetrating hand vertices, cm   same
CR (per frame)             share of hand vertices with *signed*         share with *unsigned* distance < 5 mm, and
                           distance <= 4.5 mm (``contact_threshold``)   **0 on frames with no penetrating vertex**
IV (per frame)             exact volume of sealed hand ∩ object         object surface-shell voxels (5 mm, trimesh
                           (manifold3d boolean; filled 1 mm voxels if   ``voxelized``) inside the *open* hand, m^3
                           manifold3d rejects a mesh), cm^3             -> cm^3 (x1e6); only on penetrating frames
IV/ID per sequence         mean over penetrating frames (0 if none)     same (reference ``_contact`` keys)
CR per sequence            mean over all frames                         mean over penetrating frames (``_contact``)
Phy                        paper appendix: share of frames with         share of *moving* frames (mean object vertex
                           CR_r > 1 % or CR_l > 1 %; plus ``Phy_moving``: displacement > 1 cm between evaluated
                           the same test over moving frames (object     frames) with CR_l + CR_r > 2 %; NaN if none
                           speed > 6.25 cm/s)                           moves, and such sequences are dropped from
                                                                        every dataset mean (as the reference)
IVU                        (IV_r+IV_l)/(CR_r M_r + CR_l M_l), M = mean  same formula (the reference code has none)
                           posed open-hand area, cm; pooled per
                           sequence and on the dataset means
SD                         ``sd_rms`` and ``sd_squared`` both reported  ``sd_rms``: mean pairwise Euclidean distance
                                                                        / sqrt(T*V) over frames [::10], metres
=========================  ===========================================  ==============================================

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
        name="exact", contact_threshold=0.0045, signed_contact=True, gate_contact=False,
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
