"""Objects for the synthetic generator: procedural watertight families and user mesh folders.

Canonical object frame (every object here, procedural or loaded): metres, **z is the object's
"up"** (a mug or bottle stands upright when its canonical frame is placed with z up), and the
axis-aligned bounding box is centred at the origin (as in GraspXL's object meshes). The
generator puts an object on the support plane by translating it so its lowest vertex touches
the plane.

Procedural families (all watertight, every bounding-box extent in [3, 25] cm):
box, cylinder, sphere, ellipsoid, capsule, cone, frustum, torus, mug (hollow body + handle),
bottle (body + shoulder + neck), bowl (hollow), superquadric.

>>> obj = make_object("mug", np.random.default_rng(0))
>>> obj.name, obj.category, obj.vertices.shape, obj.is_watertight
('mug', 'mug', (V, 3), True)
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import manifold3d as m3
import numpy as np
import trimesh

from hoflow.errors import InputError

MIN_EXTENT = 0.03   # m: smallest allowed bounding-box side of a procedural object
MAX_EXTENT = 0.25   # m: largest allowed bounding-box side
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
SEGMENTS = 48       # circular segments of revolved / cylindrical shapes


@dataclass
class SynthObject:
    """One rigid object in its canonical frame.

    Attributes:
        name: noun used in prompts ("mug", "bottle", "ball", ...).
        category: family or dataset category ("mug", "superquadric", "binoculars", ...).
        vertices: (V,3) float64, metres, bbox-centred, z up.
        faces: (F,3) int64 triangle indices.
        is_watertight: closed 2-manifold (signed distance sign is then reliable).
        source: "procedural:<family>" or the mesh file path.
        params: the sampled shape parameters (metres), for provenance.
    """

    name: str
    category: str
    vertices: np.ndarray
    faces: np.ndarray
    is_watertight: bool
    source: str
    params: dict = field(default_factory=dict)

    @property
    def extents(self) -> np.ndarray:
        """(3,) bounding-box side lengths in metres."""
        return self.vertices.max(0) - self.vertices.min(0)

    def trimesh(self) -> trimesh.Trimesh:
        """The mesh as an (unprocessed) ``trimesh.Trimesh``."""
        return trimesh.Trimesh(self.vertices, self.faces, process=False)


# ----------------------------------------------------------------------------- helpers

def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _from_manifold(man: m3.Manifold) -> tuple[np.ndarray, np.ndarray]:
    mesh = man.to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, dtype=np.int64)
    return v, f


def _revolve(profile: list[tuple[float, float]]) -> m3.Manifold:
    """Revolve a closed (r, z) polygon (counter-clockwise, r >= 0) about the z axis."""
    return m3.Manifold.revolve(m3.CrossSection([np.asarray(profile, dtype=np.float64)]),
                               SEGMENTS)


def _centred(v: np.ndarray) -> np.ndarray:
    return v - 0.5 * (v.max(0) + v.min(0))


def _finish(name: str, category: str, v: np.ndarray, f: np.ndarray, params: dict,
            source: str | None = None) -> SynthObject:
    # Split long triangles (cylinder caps, box faces) so sampled points and distances are even;
    # manifold's refinement keeps the surface closed (no T-junctions).
    man = m3.Manifold(m3.Mesh(vert_properties=np.asarray(v, np.float32),
                              tri_verts=np.asarray(f, np.uint32)))
    if man.status() == m3.Error.NoError:
        v, f = _from_manifold(man.refine_to_length(0.02))
    tm = trimesh.Trimesh(v, f, process=False)   # already indexed; merging could pinch thin parts
    return SynthObject(name=name, category=category, vertices=_centred(np.asarray(tm.vertices)),
                       faces=np.asarray(tm.faces, dtype=np.int64),
                       is_watertight=bool(tm.is_watertight), source=source or f"procedural:{category}",
                       params={k: round(float(x), 5) for k, x in params.items()})


# ----------------------------------------------------------------------------- families
# Each builder takes an rng and returns (vertices, faces, params, name). Sizes are chosen so
# that at least one cross-section fits a one-hand grasp (<= ~10 cm across).

def _box(rng):
    a, b = _u(rng, 0.04, 0.09), _u(rng, 0.04, 0.16)
    c = _u(rng, 0.04, 0.22)
    m = trimesh.creation.box(extents=(a, b, c))
    return m.vertices, m.faces, dict(x=a, y=b, z=c), rng.choice(["box", "block", "carton"])


def _cylinder(rng):
    r, h = _u(rng, 0.02, 0.045), _u(rng, 0.05, 0.22)
    m = trimesh.creation.cylinder(radius=r, height=h, sections=SEGMENTS)
    return m.vertices, m.faces, dict(radius=r, height=h), rng.choice(["can", "cylinder", "tube"])


def _sphere(rng):
    r = _u(rng, 0.025, 0.06)
    m = trimesh.creation.icosphere(subdivisions=3, radius=r)
    return m.vertices, m.faces, dict(radius=r), rng.choice(["ball", "sphere"])


def _ellipsoid(rng):
    r = np.array([_u(rng, 0.02, 0.045), _u(rng, 0.02, 0.06), _u(rng, 0.025, 0.1)])
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return m.vertices * r, m.faces, dict(rx=r[0], ry=r[1], rz=r[2]), \
        rng.choice(["egg", "ellipsoid"])


def _capsule(rng):
    r, h = _u(rng, 0.015, 0.04), _u(rng, 0.03, 0.15)
    m = trimesh.creation.capsule(height=h, radius=r, count=[24, 24])
    return m.vertices, m.faces, dict(radius=r, height=h), rng.choice(["capsule", "pill"])


def _cone(rng):
    r, h = _u(rng, 0.025, 0.05), _u(rng, 0.06, 0.2)
    man = _revolve([(0.0, 0.0), (r, 0.0), (0.0, h)])
    v, f = _from_manifold(man)
    return v, f, dict(radius=r, height=h), "cone"


def _frustum(rng):
    r0, r1, h = _u(rng, 0.02, 0.045), _u(rng, 0.015, 0.045), _u(rng, 0.05, 0.2)
    man = _revolve([(0.0, 0.0), (r0, 0.0), (r1, h), (0.0, h)])
    v, f = _from_manifold(man)
    return v, f, dict(r_bottom=r0, r_top=r1, height=h), rng.choice(["cup", "frustum"])


def _torus(rng):
    minor = _u(rng, 0.0155, 0.022)    # tube diameter >= 3 cm keeps every extent >= 3 cm
    major = _u(rng, 1.8 * minor, 0.07)
    m = trimesh.creation.torus(major_radius=major, minor_radius=minor,
                               major_sections=48, minor_sections=16)
    return m.vertices, m.faces, dict(major=major, minor=minor), rng.choice(["ring", "donut"])


def _mug(rng):
    r, h = _u(rng, 0.03, 0.045), _u(rng, 0.07, 0.12)
    wall, base = _u(rng, 0.004, 0.007), _u(rng, 0.006, 0.01)
    body = _revolve([(0.0, 0.0), (r, 0.0), (r, h), (r - wall, h), (r - wall, base),
                     (0.0, base)])
    # Handle: a torus in the x-z plane, centred just outside the wall, minus the cup's inside.
    hr, tube = _u(rng, 0.022, 0.032), _u(rng, 0.005, 0.008)
    hr = min(hr, 0.45 * h)
    ring = _revolve([(hr - tube, -tube), (hr + tube, -tube), (hr + tube, tube),
                     (hr - tube, tube)]).rotate([90.0, 0.0, 0.0]).translate([r, 0.0, 0.5 * h])
    inside = m3.Manifold.cylinder(h, r - 0.5 * wall, r - 0.5 * wall, SEGMENTS)
    man = body + (ring - inside)
    v, f = _from_manifold(man)
    return v, f, dict(radius=r, height=h, wall=wall, handle_radius=hr, handle_tube=tube), "mug"


def _bottle(rng):
    r, h = _u(rng, 0.025, 0.045), _u(rng, 0.08, 0.15)
    rn, hn = _u(rng, 0.01, 0.016), _u(rng, 0.03, 0.06)
    shoulder = _u(rng, 0.02, 0.04)
    man = _revolve([(0.0, 0.0), (r, 0.0), (r, h), (rn, h + shoulder), (rn, h + shoulder + hn),
                    (0.0, h + shoulder + hn)])
    v, f = _from_manifold(man)
    return v, f, dict(radius=r, body_height=h, neck_radius=rn, neck_height=hn), "bottle"


def _bowl(rng):
    r, wall = _u(rng, 0.05, 0.09), _u(rng, 0.004, 0.008)
    foot = 0.15 * r                    # flat foot: cut the bottom of the sphere
    depth = foot + _u(rng, 0.032, 0.75 * r)   # bowl height (depth - foot) >= 3.2 cm
    outer = m3.Manifold.sphere(r, 2 * SEGMENTS)
    shell = outer - m3.Manifold.sphere(r - wall, 2 * SEGMENTS)
    # Keep the slab between the foot plane z = -r + foot and the rim plane z = -r + depth.
    lo, hi = -r + foot, -r + depth
    slab = m3.Manifold.cube([3 * r, 3 * r, hi - lo], True).translate([0.0, 0.0, 0.5 * (lo + hi)])
    # A solid disc fills the foot hole so the bowl has a flat bottom.
    disc = (outer ^ m3.Manifold.cube([3 * r, 3 * r, wall], True).translate(
        [0.0, 0.0, lo + 0.5 * wall]))
    man = (shell ^ slab) + disc
    v, f = _from_manifold(man)
    return v, f, dict(radius=r, depth=depth, wall=wall), "bowl"


def _superquadric(rng):
    a = np.array([_u(rng, 0.02, 0.045), _u(rng, 0.02, 0.06), _u(rng, 0.02, 0.08)])
    e = _u(rng, 0.3, 1.6)             # < 1 boxy, 1 ellipsoid, > 1 pinched
    p = 2.0 / e

    def inside(x, y, z):
        # Positive inside (manifold's convention); scaled so it is roughly a distance.
        s = (abs(x / a[0]) ** p + abs(y / a[1]) ** p + abs(z / a[2]) ** p) ** (e / 2.0)
        return float((1.0 - s) * a.min())

    pad = 0.004
    bounds = [-a[0] - pad, -a[1] - pad, -a[2] - pad, a[0] + pad, a[1] + pad, a[2] + pad]
    man = m3.Manifold.level_set(inside, bounds, float(a.min() / 4.0))
    v, f = _from_manifold(man)
    return v, f, dict(ax=a[0], ay=a[1], az=a[2], exponent=e), \
        rng.choice(["block", "bar", "pebble"]) if e < 1.0 else rng.choice(["pebble", "stone"])


FAMILIES = {
    "box": _box, "cylinder": _cylinder, "sphere": _sphere, "ellipsoid": _ellipsoid,
    "capsule": _capsule, "cone": _cone, "frustum": _frustum, "torus": _torus, "mug": _mug,
    "bottle": _bottle, "bowl": _bowl, "superquadric": _superquadric,
}


def make_object(family: str, rng: np.random.Generator) -> SynthObject:
    """Build one random watertight object of ``family`` (a key of :data:`FAMILIES`)."""
    if family not in FAMILIES:
        raise InputError("make_object", "family", f"one of {sorted(FAMILIES)}", got=repr(family))
    v, f, params, name = FAMILIES[family](rng)
    return _finish(str(name), family, np.asarray(v, np.float64), np.asarray(f, np.int64), params)


def procedural_objects(num: int, seed: int = 0) -> list[SynthObject]:
    """``num`` procedural objects cycling through the families; object i uses seed (seed, i)."""
    fams = list(FAMILIES)
    out = []
    for i in range(num):
        rng = np.random.default_rng([seed, i])
        out.append(make_object(fams[i % len(fams)], rng))
    return out


# ----------------------------------------------------------------------------- user meshes

_HEX_ID = re.compile(r"^[0-9a-f]{16,}$")


def _name_from_file(path: Path) -> tuple[str, str]:
    """File name -> (prompt noun, category). 'bowl_s107.ply' -> ('bowl', 'bowl');
    'mug_handle_3' -> ('mug handle', 'mug_handle'); a GraspXL hex uid -> ('object', 'object')."""
    stem = path.stem.lower()
    if _HEX_ID.match(stem):
        return "object", "object"
    parts = [p for p in re.split(r"[_\-\s]+", stem) if p]
    words = [p for p in parts if not re.fullmatch(r"s?\d+[a-z]?|\d.*", p)]
    if not words:
        return "object", "object"
    return " ".join(words), "_".join(words)


def load_object_file(path: str | Path, min_extent: float = 0.01,
                     max_extent: float = 0.6) -> SynthObject:
    """Load one mesh file (metres) into a canonical :class:`SynthObject` (bbox-centred).

    Raises :class:`InputError` when the file is not a triangle mesh or its largest extent is
    outside [min_extent, max_extent] metres (usually a millimetre- or centimetre-unit file).
    """
    path = Path(path)
    try:
        tm = trimesh.load(path, force="mesh", process=True)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise InputError(path, None, "a readable triangle mesh", got=type(e).__name__) from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise InputError(path, "faces", "a non-empty triangle mesh", got="no faces")
    ext = float(tm.extents.max())
    if not (min_extent <= ext <= max_extent):
        raise InputError(path, "scale", f"largest extent in [{min_extent}, {max_extent}] m "
                         "(meshes must be in metres)", got=f"{ext:.4g}")
    name, cat = _name_from_file(path)
    return SynthObject(name=name, category=cat, vertices=_centred(np.asarray(tm.vertices, np.float64)),
                       faces=np.asarray(tm.faces, np.int64), is_watertight=bool(tm.is_watertight),
                       source=str(path))


def load_object_folder(folder: str | Path, max_extent: float = 0.3) -> tuple[list[SynthObject], list[str]]:
    """Load every mesh under ``folder`` (recursively; sorted for determinism).

    Returns (objects, skipped) where ``skipped`` lists "path: reason" for files that failed the
    scale check (largest extent outside [1 cm, max_extent]) or could not be read. Non-watertight
    meshes are kept; the grasp code then uses winding-number inside tests for them.
    Raises :class:`InputError` when the folder is missing or yields no usable mesh.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, None, "a folder of mesh files (.obj/.ply/.stl/.off/.glb)",
                         got="no such folder")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
    objs, skipped = [], []
    for p in files:
        try:
            objs.append(load_object_file(p, max_extent=max_extent))
        except InputError as e:
            skipped.append(str(e))
    if not objs:
        raise InputError(folder, None, "at least one mesh in metres with largest extent in "
                         f"[0.01, {max_extent}] m", got=f"{len(files)} files, none usable")
    return objs, skipped
