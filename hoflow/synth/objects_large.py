"""Large procedural objects that need two hands (bimanual intents, :mod:`hoflow.synth.twohand`).

Same canonical frame as :mod:`hoflow.synth.objects` (metres, z up, bbox-centred, watertight),
sizes between :data:`MIN_LARGE_EXTENT` (15 cm) and :data:`MAX_LARGE_EXTENT` (40 cm) across the
table, too wide for one hand to span (:func:`needs_two_hands`): the two palms press on
opposite sides. Every object is at least :data:`MIN_LARGE_HEIGHT` (7 cm) tall, so a palm held
sideways (thumb up; the little-finger edge reaches ~6 cm below the palm centre) fits on its
side above the table.

Families: box (carton, crate), bucket (hollow cylinder), bowl (large hollow bowl), basin
(wide shallow tub) and tray (rectangular, raised rim). Hollow walls are 8-12 mm thick: the
grasp search's distance grid (:class:`hoflow.synth.grasp.GraspSampler`, ~7 mm cells for these
sizes) resolves them.

>>> obj = make_large_object("basin", np.random.default_rng(0))
>>> needs_two_hands(obj)
True
"""

from __future__ import annotations

import manifold3d as m3
import numpy as np
import trimesh

from hoflow.errors import InputError
from hoflow.synth.objects import SEGMENTS, SynthObject, _finish, _from_manifold, _revolve, _u

__all__ = ["LARGE_FAMILIES", "make_large_object", "needs_two_hands", "MIN_LARGE_EXTENT",
           "MAX_LARGE_EXTENT", "MIN_LARGE_HEIGHT", "TWO_HAND_SPAN"]

MIN_LARGE_EXTENT = 0.15   # m: smallest horizontal side of a large object
MAX_LARGE_EXTENT = 0.40   # m: largest side
MIN_LARGE_HEIGHT = 0.07   # m
TWO_HAND_SPAN = 0.14      # m: narrower than this across the table in every direction: one hand


def needs_two_hands(obj: SynthObject) -> bool:
    """True when the object is too wide for one hand: its narrowest horizontal width (over 12
    directions through the z axis, not just the bbox sides) is at least :data:`TWO_HAND_SPAN`."""
    ang = np.linspace(0, np.pi, 12, endpoint=False)
    proj = obj.vertices[:, :2] @ np.stack([np.cos(ang), np.sin(ang)])
    return bool((proj.max(0) - proj.min(0)).min() >= TWO_HAND_SPAN)


def _open_box(x: float, y: float, z: float, wall: float, base: float) -> m3.Manifold:
    outer = m3.Manifold.cube([x, y, z], True)
    inner = m3.Manifold.cube([x - 2 * wall, y - 2 * wall, z], True).translate([0.0, 0.0, base])
    return outer - inner


def _large_box(rng):
    x, y, z = _u(rng, 0.16, 0.40), _u(rng, 0.16, 0.32), _u(rng, 0.10, 0.30)
    m = trimesh.creation.box(extents=(x, y, z))
    return m.vertices, m.faces, dict(x=x, y=y, z=z), rng.choice(["box", "carton", "crate"])


def _bucket(rng):
    r, h = _u(rng, 0.08, 0.15), _u(rng, 0.12, 0.28)
    wall, base = _u(rng, 0.008, 0.012), _u(rng, 0.01, 0.015)
    r0 = r * _u(rng, 0.8, 1.0)                         # slightly narrower at the bottom
    man = _revolve([(0.0, 0.0), (r0, 0.0), (r, h), (r - wall, h), (r0 - wall, base), (0.0, base)])
    v, f = _from_manifold(man)
    return v, f, dict(radius=r, r_bottom=r0, height=h, wall=wall), \
        rng.choice(["bucket", "pot", "planter"])


def _large_bowl(rng):
    r, wall = _u(rng, 0.085, 0.13), _u(rng, 0.008, 0.012)
    foot = 0.15 * r
    lo = max(MIN_LARGE_HEIGHT, 0.55 * r)
    # r < 8.75 cm: 0.8 r is below the minimum height; take the minimum (same random stream)
    depth = foot + _u(rng, lo, max(lo, 0.8 * r))
    outer = m3.Manifold.sphere(r, 2 * SEGMENTS)
    shell = outer - m3.Manifold.sphere(r - wall, 2 * SEGMENTS)
    lo, hi = -r + foot, -r + depth
    slab = m3.Manifold.cube([3 * r, 3 * r, hi - lo], True).translate([0.0, 0.0, 0.5 * (lo + hi)])
    disc = outer ^ m3.Manifold.cube([3 * r, 3 * r, wall], True).translate(
        [0.0, 0.0, lo + 0.5 * wall])
    v, f = _from_manifold((shell ^ slab) + disc)
    return v, f, dict(radius=r, depth=depth, wall=wall), rng.choice(["bowl", "salad bowl",
                                                                     "mixing bowl"])


def _basin(rng):
    r, h = _u(rng, 0.13, 0.20), _u(rng, 0.08, 0.15)
    wall, base = _u(rng, 0.008, 0.012), _u(rng, 0.01, 0.014)
    r0 = r * _u(rng, 0.7, 0.85)
    man = _revolve([(0.0, 0.0), (r0, 0.0), (r, h), (r - wall, h), (r0 - wall, base), (0.0, base)])
    v, f = _from_manifold(man)
    return v, f, dict(radius=r, r_bottom=r0, height=h, wall=wall), rng.choice(["basin", "tub"])


def _tray(rng):
    x, y, z = _u(rng, 0.25, 0.40), _u(rng, 0.18, 0.30), _u(rng, MIN_LARGE_HEIGHT, 0.09)
    wall, base = _u(rng, 0.008, 0.012), _u(rng, 0.008, 0.012)
    v, f = _from_manifold(_open_box(x, y, z, wall, base))
    return v, f, dict(x=x, y=y, z=z, wall=wall), "tray"


LARGE_FAMILIES = {"large_box": _large_box, "bucket": _bucket, "large_bowl": _large_bowl,
                  "basin": _basin, "tray": _tray}


def make_large_object(family: str, rng: np.random.Generator) -> SynthObject:
    """Build one random watertight large object of ``family`` (a key of :data:`LARGE_FAMILIES`)."""
    if family not in LARGE_FAMILIES:
        raise InputError("make_large_object", "family", f"one of {sorted(LARGE_FAMILIES)}",
                         got=repr(family))
    v, f, params, name = LARGE_FAMILIES[family](rng)
    return _finish(str(name), family, np.asarray(v, np.float64), np.asarray(f, np.int64), params)
