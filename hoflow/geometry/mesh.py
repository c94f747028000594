"""Object mesh I/O, checks and sampling (numpy; trimesh for parsing only).

* :func:`load_mesh` reads .obj / .ply / .stl / .off / .glb / .gltf into float32 vertices (V,3)
  in metres and int64 triangle faces (F,3). Scenes with several geometries are concatenated
  (with their scene-graph transforms applied). Polygons are triangulated; duplicate vertices
  (e.g. STL's per-face vertices) are merged so topology queries work.
* :func:`validate_mesh` is the same set of checks for in-memory arrays.
* :func:`watertight_report` summarises topology (watertight, winding, components, Euler
  characteristic, volume, extent).
* :func:`sample_surface` draws seeded, area-uniform points on the surface (the paper samples
  1,024 object points).
* :func:`center_mesh` moves the bounding-box centre / centroid to the origin.

Units: hoflow works in metres. Meshes from CAD tools are often in millimetres; when the largest
bounding-box extent exceeds :data:`MM_EXTENT_THRESHOLD` (2 m, far above any hand-held object)
:func:`load_mesh` warns with :class:`UnitsWarning` and sets ``Mesh.likely_millimetres`` so a
command can point the user at ``--scale 0.001``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoflow.errors import InputError

__all__ = [
    "Mesh", "UnitsWarning", "WatertightReport", "SUPPORTED_FORMATS", "MM_EXTENT_THRESHOLD",
    "load_mesh", "validate_mesh", "looks_like_millimetres", "watertight_report",
    "sample_surface", "center_mesh", "face_areas",
]

SUPPORTED_FORMATS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
MM_EXTENT_THRESHOLD = 2.0  # metres; a hand-held object larger than this is almost surely mm


class UnitsWarning(UserWarning):
    """The mesh's size suggests it is not in metres (most likely millimetres)."""


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: ``vertices`` (V,3) float32 metres, ``faces`` (F,3) int64.

    Unpacks like a pair, so ``v, f = load_mesh(path)`` works; ``mesh[0]`` / ``mesh[1]`` too.
    ``likely_millimetres`` is True when the largest extent exceeds 2 m (see module docs).
    """

    vertices: np.ndarray
    faces: np.ndarray
    source: str = "mesh"
    likely_millimetres: bool = False

    def __iter__(self):
        return iter((self.vertices, self.faces))

    def __len__(self) -> int:
        return 2

    def __getitem__(self, i: int) -> np.ndarray:
        return (self.vertices, self.faces)[i]

    @property
    def extent(self) -> np.ndarray:
        """(3,) bounding-box size along x, y, z in metres."""
        return np.ptp(self.vertices, axis=0)


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------

def validate_mesh(vertices, faces, source: object = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Check arrays and return ``(vertices float32 (V,3), faces int64 (F,3))``.

    Raises :class:`InputError` (naming ``source``) for: vertices not (V,3); faces not (F,3)
    triangles; no faces; non-finite vertices; face indices outside ``[0, V)``.
    Accepts numpy arrays, torch tensors or nested lists.
    """
    v = np.asarray(_to_numpy(vertices))
    f = np.asarray(_to_numpy(faces))
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(source, "vertices", "a (V, 3) array", got=f"shape {v.shape}")
    if f.size == 0:
        raise InputError(source, "faces", "a non-empty (F, 3) triangle array", got="0 faces")
    if f.ndim != 2 or f.shape[1] != 3:
        what = f"faces with {f.shape[1]} vertices" if f.ndim == 2 else f"shape {f.shape}"
        raise InputError(source, "faces", "triangles, a (F, 3) array", got=what)
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.mod(f, 1) == 0):
            raise InputError(source, "faces", "integer vertex indices", got=str(f.dtype))
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise InputError(source, "vertices", "finite coordinates",
                         got=f"{int(bad.sum())} vertices with NaN/inf (first at index {int(np.argmax(bad))})")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(source, "faces", f"vertex indices in [0, {len(v)})",
                         got=f"indices from {int(f.min())} to {int(f.max())}")
    return v.astype(np.float32), f


def looks_like_millimetres(vertices) -> bool:
    """True when the largest bounding-box extent of (V,3) vertices exceeds 2 m."""
    v = np.asarray(_to_numpy(vertices))
    return bool(len(v) and np.ptp(v, axis=0).max() > MM_EXTENT_THRESHOLD)


def _to_numpy(x):
    if hasattr(x, "detach"):  # torch tensor, without importing torch here
        return x.detach().cpu().numpy()
    return x


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------

def _check_obj_faces(path: Path) -> None:
    """trimesh silently drops OBJ faces with < 3 vertices; report them instead."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            if line.startswith("f ") or line.startswith("f\t"):
                n = len(line.split()) - 1
                if n < 3:
                    raise InputError(path, f"line {lineno}", "a face with >= 3 vertices",
                                     got=f"{n} vertex index(es)")


def _looks_like_text(head: bytes) -> bool:
    """No NUL bytes and (almost) no control characters other than whitespace."""
    if b"\x00" in head:
        return False
    ctrl = sum(1 for b in head if b < 32 and b not in (9, 10, 12, 13))
    return ctrl <= len(head) // 100


def _sniff(path: Path, suffix: str) -> None:
    """Refuse content that cannot be a ``suffix`` mesh before trimesh parses it: trimesh's
    own errors for such files name its internals (a missing optional text-decoding module,
    a 'model.gltf' it looked for) instead of the file's problem."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)

    def bad(why: str) -> InputError:
        return InputError(path, None, f"a readable {suffix} mesh", got=why)
    if suffix == ".stl":
        size = path.stat().st_size
        if size >= 84 and 84 + 50 * int.from_bytes(head[80:84], "little") == size:
            return                                             # binary STL
        if _looks_like_text(head) and head.lstrip()[:5].lower() == b"solid":
            return                                             # ASCII STL
        raise bad("neither a binary STL (its size does not match the triangle count in its "
                  "header) nor an ASCII STL (text starting with 'solid')")
    if suffix == ".ply" and not head.startswith(b"ply"):
        raise bad("no 'ply' header line")
    if suffix == ".glb" and head[:4] != b"glTF":
        raise bad("no binary glTF header ('glTF')")
    if suffix in (".obj", ".off", ".gltf") and not _looks_like_text(head):
        raise bad(f"binary data ({suffix} is a text format)")
    if suffix == ".gltf":
        import json
        try:
            doc = json.loads(path.read_text(encoding="utf-8", errors="replace"))
        except ValueError as e:
            raise bad(f"text that is not glTF JSON ({e.msg} at line {e.lineno})") from None
        if not isinstance(doc, dict) or "asset" not in doc:
            raise bad("JSON without a glTF 'asset' object")


def load_mesh(path, scale: float | None = None, merge_vertices: bool = True) -> Mesh:
    """Load a triangle mesh file; returns a :class:`Mesh` (unpacks as ``vertices, faces``).

    Args:
        path: .obj, .ply, .stl, .off, .glb or .gltf file. Multi-geometry scenes are
            concatenated into one mesh; polygons are triangulated.
        scale: multiply vertices by this factor (e.g. 0.001 for a millimetre file).
        merge_vertices: merge vertices at identical positions (STL stores 3 per face).

    Returns:
        Mesh with ``vertices`` (V,3) float32 metres and ``faces`` (F,3) int64.

    Raises:
        InputError: missing file, unsupported or unreadable format (garbage of any supported
            extension: one line naming the file and what is wrong with it), no triangles,
            faces with fewer than 3 vertices, NaN/inf vertices, bad ``scale``.

    Warns:
        UnitsWarning: when the (scaled) largest extent exceeds 2 m; suggests ``--scale 0.001``.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, None, "an existing mesh file", got="no such file")
    if not path.is_file():
        raise InputError(path, None, "a mesh file", got="a directory" if path.is_dir() else "not a file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_FORMATS:
        raise InputError(path, "format", "one of " + ", ".join(SUPPORTED_FORMATS),
                         got=repr(suffix or "no extension"))
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise InputError("--scale", None, "a positive finite number", got=scale)
    if path.stat().st_size == 0:
        raise InputError(path, None, f"a non-empty {suffix} mesh file", got="an empty file")
    _sniff(path, suffix)
    if suffix == ".obj":
        _check_obj_faces(path)

    import trimesh  # deferred: importing trimesh costs ~0.3 s and most commands need no mesh

    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for malformed files
        if isinstance(err, (ImportError, OSError)):  # its internals, not the file's problem
            why = f"content trimesh cannot parse as {suffix}"
        else:
            why = f"{type(err).__name__}: {' '.join(str(err).split())[:160]}"
        raise InputError(path, None, f"a readable {suffix} mesh", got=why) from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(path, None, "a triangle mesh", got=type(loaded).__name__)

    v = np.asarray(loaded.vertices, dtype=np.float64)
    f = np.asarray(loaded.faces)
    if f.size == 0:
        raise InputError(path, "faces", "at least one triangle", got="0 faces")
    v, f = validate_mesh(v, f, source=path)
    if merge_vertices:
        merged = trimesh.Trimesh(v.astype(np.float64), f, process=False)
        merged.merge_vertices(merge_tex=True, merge_norm=True)
        v, f = validate_mesh(merged.vertices, merged.faces, source=path)
    if scale is not None:
        v = (v.astype(np.float64) * float(scale)).astype(np.float32)

    mm = looks_like_millimetres(v)
    if mm:
        extent = float(np.ptp(v, axis=0).max())
        warnings.warn(
            f"{path}: largest extent is {extent:.3g} m (> {MM_EXTENT_THRESHOLD:g} m); the file is "
            "probably in millimetres; pass --scale 0.001 (scale=0.001) to convert to metres",
            UnitsWarning, stacklevel=2)
    return Mesh(vertices=v, faces=f, source=str(path), likely_millimetres=mm)


# --------------------------------------------------------------------------------------------
# topology report
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WatertightReport:
    """Topology summary of a triangle mesh (see :func:`watertight_report`)."""

    watertight: bool               # every edge is shared by exactly two faces
    winding_consistent: bool       # neighbouring faces traverse their shared edge oppositely
    num_components: int            # connected pieces (via shared vertices)
    euler_number: int              # V - E + F over referenced vertices (2 per closed sphere)
    volume: float | None           # m^3, signed (negative = inside-out); None if not watertight
    extent: tuple[float, float, float]  # bounding-box size in metres

    def summary(self) -> str:
        """One line for CLI output."""
        vol = "n/a" if self.volume is None else f"{self.volume:.4g} m^3"
        ext = " x ".join(f"{e:.3g}" for e in self.extent)
        return (f"watertight={self.watertight} winding_consistent={self.winding_consistent} "
                f"components={self.num_components} euler={self.euler_number} volume={vol} extent={ext} m")


def watertight_report(vertices, faces) -> WatertightReport:
    """Topology of (V,3) vertices / (F,3) faces, as given (no vertex merging).

    Volume is the signed divergence-theorem volume and is reported only for watertight meshes.
    """
    import trimesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v, f = validate_mesh(vertices, faces)
    edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, edge_counts = np.unique(edges, axis=0, return_counts=True)
    watertight = bool((edge_counts == 2).all())
    used = np.unique(f)
    euler = int(len(used) - len(edge_counts) + len(f))
    adj = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(v), len(v)))
    _, labels = connected_components(adj, directed=False)
    num_components = int(len(np.unique(labels[used])))
    tm = trimesh.Trimesh(v.astype(np.float64), f, process=False)
    winding = bool(tm.is_winding_consistent)
    volume = float(tm.volume) if watertight else None
    extent = tuple(float(e) for e in np.ptp(v[used], axis=0))
    return WatertightReport(watertight, winding, num_components, euler, volume, extent)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# sampling and centring
# --------------------------------------------------------------------------------------------

def face_areas(vertices, faces) -> np.ndarray:
    """(F,) triangle areas in m^2 (float64)."""
    v = np.asarray(_to_numpy(vertices), dtype=np.float64)
    tri = v[np.asarray(_to_numpy(faces))]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def sample_surface(vertices, faces, n: int = 1024, seed: int | np.random.Generator = 0,
                   return_face_ids: bool = False):
    """Seeded area-uniform samples on a triangle surface.

    Faces are drawn with probability proportional to area, then a point uniform in the
    triangle via ``sqrt`` barycentrics: ``s = sqrt(r1)``, weights ``(1 - s, s (1 - r2), s r2)``.

    Args:
        vertices: (V,3) metres. faces: (F,3) int.
        n: number of points (the paper uses 1024).
        seed: an int seed or a ``numpy.random.Generator``; same seed -> same points.
        return_face_ids: also return which face each point was drawn from.

    Returns:
        points (n,3) in the vertices' float dtype (float32 for integer input); with
        ``return_face_ids`` the pair ``(points, face_ids (n,) int64)``.
    """
    v, f = validate_mesh(vertices, faces)
    v = np.asarray(_to_numpy(vertices), dtype=np.float64)  # sample in float64, cast at the end
    if not (isinstance(n, (int, np.integer)) and n > 0):
        raise InputError("sample_surface", "n", "a positive integer", got=n)
    areas = face_areas(v, f)
    total = areas.sum()
    if not total > 0:
        raise InputError("sample_surface", "faces", "a surface with positive area", got="total area 0")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    face_ids = rng.choice(len(f), size=int(n), p=areas / total).astype(np.int64)
    r1, r2 = rng.random(int(n)), rng.random(int(n))
    s = np.sqrt(r1)
    w = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)  # (n, 3) barycentric weights
    tri = v[f[face_ids]]                                      # (n, 3 corners, 3 xyz)
    points = np.einsum("nk,nkd->nd", w, tri)
    out_dtype = np.asarray(_to_numpy(vertices)).dtype
    if not np.issubdtype(out_dtype, np.floating):
        out_dtype = np.float32
    points = points.astype(out_dtype)
    return (points, face_ids) if return_face_ids else points


CENTER_MODES = ("bbox", "centroid", "area")


def center_mesh(vertices, mode: str = "bbox", faces=None) -> tuple[np.ndarray, np.ndarray]:
    """Translate (V,3) vertices so a centre lands at the origin.

    Modes: ``'bbox'`` bounding-box centre; ``'centroid'`` mean of the vertices; ``'area'``
    area-weighted surface centroid (needs ``faces``; independent of tessellation density).

    Returns:
        ``(vertices - offset, offset)``: centred vertices (same dtype) and the (3,) offset, so
        ``centred + offset`` gives the original vertices back.
    """
    v = np.asarray(_to_numpy(vertices))
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InputError("center_mesh", "vertices", "a non-empty (V, 3) array", got=f"shape {v.shape}")
    if mode not in CENTER_MODES:
        raise InputError("center_mesh", "mode", "one of " + ", ".join(CENTER_MODES), got=repr(mode))
    v64 = v.astype(np.float64)
    if mode == "bbox":
        offset = 0.5 * (v64.min(axis=0) + v64.max(axis=0))
    elif mode == "centroid":
        offset = v64.mean(axis=0)
    else:
        if faces is None:
            raise InputError("center_mesh", "faces", "faces for mode 'area'", got="None")
        _, f = validate_mesh(v64, faces)
        areas = face_areas(v64, f)
        offset = (areas[:, None] * v64[f].mean(axis=1)).sum(0) / areas.sum()
    out_dtype = v.dtype if np.issubdtype(v.dtype, np.floating) else np.float32
    return (v64 - offset).astype(out_dtype), offset.astype(out_dtype)
