"""Offscreen video (mp4 / gif) of a motion with no GPU: a small numpy z-buffer rasteriser.

Why a rasteriser and not matplotlib: painter's-algorithm sorting (Poly3DCollection) gets
hand-object occlusion wrong exactly where it matters (fingers wrapping an object); a z-buffer
is exact per pixel. Everything is vectorised numpy; the image is rendered at ``supersample``
times the output size and box-filtered down (anti-aliasing).

Camera: a perspective look-at camera (40 degree vertical field of view) aimed at the centre of
the interaction (:meth:`Scene.focus_bounds`). ``camera=(azimuth, elevation, distance)``:
azimuth in degrees about the up axis measured from the first horizontal axis (x for z-up data)
toward the second, elevation in degrees above the horizontal plane, distance in metres (None:
fit the interaction). Presets: see :data:`CAMERA_PRESETS`.

Shading: per-vertex two-sided Lambert + a little Blinn-Phong from a head light plus a key
light, interpolated over each triangle (Gouraud). The ground plane (perpendicular to the up
axis, 1 mm below the lowest point of the scene) is ray-cast per pixel with a 10 cm grid.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

import numpy as np

from hoflow.errors import InputError
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.viz.scene import CONTACT_RGB as _CONTACT
from hoflow.viz.scene import HAND_RGB, Scene, build_scene, hand_rgb, load_sequences

__all__ = ["render_video", "render_frames", "render_frame", "prepare_view", "parse_camera",
           "CAMERA_PRESETS"]

CAMERA_PRESETS = {  # name -> (azimuth deg, elevation deg, distance m or None)
    "front": (-90.0, 20.0, None), "side": (0.0, 20.0, None), "top": (-90.0, 85.0, None),
    "three-quarter": (-60.0, 28.0, None), "back": (90.0, 20.0, None),
}
DEFAULT_CAMERA = "three-quarter"
FOV_DEG = 40.0
SKIN = np.array(HAND_RGB["right"])        # the right hand; the left: hand_rgb("left")
CONTACT_RGB = np.array(_CONTACT)
OBJECT_RGB = np.array([0.50, 0.65, 0.81])
BACKGROUND = np.array([0.933, 0.945, 0.961])
GROUND_RGB = np.array([0.85, 0.865, 0.89])
_HORIZ = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}  # horizontal axes, right-handed with up
_MAX_CANDIDATES = 4_000_000  # pixel candidates per rasterisation chunk (memory bound)


# --------------------------------------------------------------------------- camera

def parse_camera(spec) -> tuple[float, float, float | None]:
    """'az,el,dist' / 'az,el' / a preset name / a tuple -> (azimuth, elevation, distance)."""
    if spec is None:
        spec = DEFAULT_CAMERA
    if isinstance(spec, str):
        if spec in CAMERA_PRESETS:
            return CAMERA_PRESETS[spec]
        parts = spec.split(",")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            vals = []
        if len(vals) not in (2, 3):
            raise InputError("--camera", None, "AZIMUTH,ELEVATION[,DISTANCE] in degrees/metres "
                             f"or a preset {sorted(CAMERA_PRESETS)}", got=repr(spec))
        spec = vals
    spec = tuple(spec)
    if len(spec) == 2:
        spec = (*spec, None)
    az, el, dist = spec
    if not (np.isfinite(az) and np.isfinite(el) and -90 <= el <= 90):
        raise InputError("--camera", "elevation", "finite angles, elevation in [-90, 90]",
                         got=spec)
    if dist is not None and not (np.isfinite(dist) and dist > 0):
        raise InputError("--camera", "distance", "a positive distance in metres", got=dist)
    return float(az), float(el), None if dist is None else float(dist)


def look_at(scene: Scene, camera) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera rotation (3,3) (rows: right, up, forward) and the eye position (3,)."""
    az, el, dist = parse_camera(camera)
    up = np.eye(3)[scene.up_index()]
    a, b = (np.eye(3)[i] for i in _HORIZ[scene.up_axis])
    lo, hi = scene.focus_bounds()
    target = (lo + hi) / 2
    if dist is None:  # the focus sphere fills ~80 % of the vertical field of view
        dist = 1.1 * np.linalg.norm(hi - lo) / 2 / np.sin(np.radians(FOV_DEG / 2))
    azr, elr = np.radians(az), np.radians(el)
    offset = np.cos(elr) * (np.cos(azr) * a + np.sin(azr) * b) + np.sin(elr) * up
    eye = target + dist * offset
    fwd = (target - eye) / np.linalg.norm(target - eye)
    ref = up if abs(fwd @ up) < 0.999 else a  # looking straight down: any horizontal "up"
    right = np.cross(fwd, ref)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, fwd)
    return np.stack([right, cam_up, fwd]), eye


# --------------------------------------------------------------------------- rasteriser

def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V,3) area-weighted unit vertex normals of a triangle mesh."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _shade(v, n, rgb, eye, key_dir):
    """Per-vertex colour (V,3): two-sided Lambert (head + key light) + ambient + specular."""
    view = eye - v
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    n = np.where((np.einsum("ij,ij->i", n, view) < 0)[:, None], -n, n)  # face the camera
    head = np.clip(np.einsum("ij,ij->i", n, view), 0, 1)
    key = np.clip(n @ key_dir, 0, 1)
    half = view + key_dir
    half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
    spec = np.clip(np.einsum("ij,ij->i", n, half), 0, 1) ** 40
    light = 0.32 + 0.38 * head + 0.42 * key
    return np.clip(rgb * light[:, None] + 0.12 * spec[:, None], 0, 1)


def _rasterise(scr, invz, col, tris, img, zbuf):
    """Z-buffered Gouraud fill of triangles into img (H,W,3) / zbuf (H,W) (1/depth, larger =
    closer). scr (V,2) pixel coords, invz (V,), col (V,3), tris (T,3) vertex indices."""
    H, W = zbuf.shape
    p = scr[tris]                                        # (T,3,2)
    x0 = np.clip(np.floor(p[..., 0].min(1)), 0, W - 1).astype(np.int64)
    x1 = np.clip(np.ceil(p[..., 0].max(1)), 0, W - 1).astype(np.int64)
    y0 = np.clip(np.floor(p[..., 1].min(1)), 0, H - 1).astype(np.int64)
    y1 = np.clip(np.ceil(p[..., 1].max(1)), 0, H - 1).astype(np.int64)
    area = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
            - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    keep = (np.abs(area) > 1e-12) & (x1 >= x0) & (y1 >= y0)
    tris, p, x0, x1, y0, y1, area = (a[keep] for a in (tris, p, x0, x1, y0, y1, area))
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    counts = bw * bh
    start = 0
    while start < len(tris):  # chunks of triangles bounded by their total pixel candidates
        csum = np.cumsum(counts[start:])
        stop = start + max(1, int(np.searchsorted(csum, _MAX_CANDIDATES)))
        sl = slice(start, stop)
        c = counts[sl]
        t = np.repeat(np.arange(stop - start), c)
        local = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        px = x0[sl][t] + local % bw[sl][t]
        py = y0[sl][t] + local // bw[sl][t]
        q = p[sl][t]                                     # (K,3,2)
        cx, cy = px + 0.5, py + 0.5                      # pixel centres
        # barycentric weights from edge functions (sign-normalised by the triangle area)
        w0 = (q[:, 1, 0] - cx) * (q[:, 2, 1] - cy) - (q[:, 2, 0] - cx) * (q[:, 1, 1] - cy)
        w1 = (q[:, 2, 0] - cx) * (q[:, 0, 1] - cy) - (q[:, 0, 0] - cx) * (q[:, 2, 1] - cy)
        a = area[sl][t]
        w0, w1 = w0 / a, w1 / a
        w2 = 1 - w0 - w1
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        idx = tris[sl][t][inside]
        w = np.stack([w0[inside], w1[inside], w2[inside]], 1)
        pid = py[inside] * W + px[inside]
        z = np.einsum("kj,kj->k", w, invz[idx])          # 1/z is linear in screen space
        flat = zbuf.reshape(-1)
        np.maximum.at(flat, pid, z)
        win = z >= flat[pid]
        img.reshape(-1, img.shape[-1])[pid[win]] = np.einsum("kj,kjc->kc", w[win], col[idx[win]])
        start = stop


def _ground(scene, R, eye, f, W, H, level, dist, img, zbuf):
    """Ray-cast the ground plane (a 10 cm grid) into img/zbuf where nothing is closer."""
    ys, xs = np.mgrid[0:H, 0:W]
    dirs_cam = np.stack([(xs + 0.5 - W / 2) / f, -(ys + 0.5 - H / 2) / f,
                         np.ones_like(xs, float)], -1)
    dirs = dirs_cam @ R                                  # camera -> world directions
    u = scene.up_index()
    denom = dirs[..., u]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (level - eye[u]) / denom                     # ray parameter == camera depth
    hit = (s > 0) & np.isfinite(s)
    pts = eye + s[..., None] * dirs
    a, b = _HORIZ[scene.up_axis]
    line = np.minimum(np.abs((pts[..., a] / 0.1 + 0.5) % 1 - 0.5),
                      np.abs((pts[..., b] / 0.1 + 0.5) % 1 - 0.5)) * 0.1
    px_size = np.maximum(s / f, 1e-6)                    # metres per pixel at that depth
    grid = np.clip(1 - line / (1.2 * px_size), 0, 1) * 0.16
    fade = np.exp(-np.maximum(s - 2 * dist, 0) / (2 * dist))  # melt into the background
    rgb = GROUND_RGB * (1 - grid[..., None]) * fade[..., None] + BACKGROUND * (1 - fade[..., None])
    z = np.where(hit, 1 / np.where(hit, s, 1), 0)
    closer = hit & (z > zbuf)
    img[closer] = rgb[closer]
    zbuf[closer] = z[closer]


def prepare_view(scene: Scene, size=(640, 480), camera=None, supersample: int = 2) -> dict:
    """Everything a fixed camera shares across frames: pose, focal length, lights and the
    ray-cast ground plane (image + depth), at the supersampled resolution."""
    W, H = int(size[0]) * supersample, int(size[1]) * supersample
    R, eye = look_at(scene, camera)
    f = (H / 2) / np.tan(np.radians(FOV_DEG / 2))
    key_dir = R.T @ np.array([-0.4, 0.8, -0.45])          # upper left, slightly from the front
    key_dir /= np.linalg.norm(key_dir)
    img = np.broadcast_to(BACKGROUND.astype(np.float32), (H, W, 3)).copy()  # f32: half the traffic
    zbuf = np.zeros((H, W))
    lo, hi = scene.focus_bounds()
    dist = float(np.linalg.norm(eye - (lo + hi) / 2))
    level = float(scene.bounds()[0][scene.up_index()] - 0.001)
    _ground(scene, R, eye, f, W, H, level, dist, img, zbuf)
    return {"R": R, "eye": eye, "f": f, "key_dir": key_dir, "size": (W, H), "level": level,
            "supersample": supersample, "ground": img, "ground_z": zbuf}


def render_frame(scene: Scene, frame: int, size=(640, 480), camera=None, supersample: int = 2,
                 contact: bool = True, title: bool = True, view: dict | None = None,
                 shadow: bool = True) -> np.ndarray:
    """One frame as a (H,W,3) uint8 RGB image. ``view``: a :func:`prepare_view` to reuse
    (then ``size``, ``camera`` and ``supersample`` come from it)."""
    view = view or prepare_view(scene, size, camera, supersample)
    R, eye, f, key_dir = view["R"], view["eye"], view["f"], view["key_dir"]
    (W, H), ss = view["size"], view["supersample"]
    meshes = [(scene.object_world_vertices_at(frame), scene.object_faces, None, None)]
    for h in scene.hands:
        meshes.append((h.vertices[frame].astype(np.float64), h.faces, h.contact[frame],
                       hand_rgb(h.side)))
    verts, cols, tris, off = [], [], [], 0
    for v, fc, flags, base in meshes:
        if flags is None:
            rgb = np.broadcast_to(OBJECT_RGB, v.shape)
        else:   # each hand its own base colour, the same contact red
            rgb = np.where((flags & contact)[:, None], CONTACT_RGB, base)
        cols.append(_shade(v, vertex_normals(v, fc), rgb, eye, key_dir))
        verts.append(v)
        tris.append(fc + off)
        off += len(v)
    v = np.concatenate(verts)
    tri_all = np.concatenate(tris)

    def project(points):
        cam = (points - eye) @ R.T
        zs = np.maximum(cam[:, 2], 1e-3)
        keep = tri_all[(cam[tri_all, 2] > 1e-3).all(1)]  # no near-plane clipping: drop
        return np.stack([W / 2 + f * cam[:, 0] / zs, H / 2 - f * cam[:, 1] / zs], 1), 1 / zs, keep

    img, zbuf = view["ground"].copy(), view["ground_z"].copy()
    if shadow:  # straight-down "noon" shadow: the meshes flattened onto the ground plane
        flat = v.copy()
        flat[:, scene.up_index()] = view["level"] + 1e-4
        scr, invz, tri = project(flat)
        mask = np.zeros((H, W, 1), np.float32)
        _rasterise(scr, invz, np.ones((len(v), 1)), tri, mask, zbuf.copy())
        img *= 1 - 0.22 * mask
    scr, invz, tri = project(v)
    _rasterise(scr, invz, np.concatenate(cols), tri, img, zbuf)
    if ss > 1:
        img = img.reshape(H // ss, ss, W // ss, ss, 3).mean((1, 3))
    out = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    if title and scene.title:
        out = _draw_title(out, scene.title, f"{frame / scene.fps:5.2f} s")
    return out


def _draw_title(img: np.ndarray, text: str, corner: str) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    size = max(11, img.shape[0] // 24)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: fixed-size bitmap font
        font = ImageFont.load_default()
    d.text((size // 2, size // 3), text, fill=(29, 36, 48), font=font)
    d.text((img.shape[1] - 5 * size, img.shape[0] - 1.5 * size), corner, fill=(86, 98, 122),
           font=font)
    return np.asarray(im)


def render_frames(scene: Scene, size=(640, 480), camera=None, frames=None, supersample: int = 2,
                  contact: bool = True, title: bool = True, progress: bool = False):
    """Yield (H,W,3) uint8 frames of ``scene`` (all frames unless ``frames`` indices given)."""
    idx = range(scene.num_frames) if frames is None else frames
    view = prepare_view(scene, size, camera, supersample)
    if progress:
        from tqdm import tqdm
        idx = tqdm(idx, desc="render", unit="frame")
    for i in idx:
        yield render_frame(scene, int(i), contact=contact, title=title, view=view)


# --------------------------------------------------------------------------- video files

def _parse_size(size) -> tuple[int, int]:
    if isinstance(size, str):
        try:
            size = tuple(int(s) for s in size.lower().split("x"))
        except ValueError:
            size = ()
    if len(size) != 2 or min(size) < 16 or max(size) > 4096:
        raise InputError("--size", None, "WIDTHxHEIGHT in pixels, 16..4096", got=size)
    return int(size[0]), int(size[1])


def render_video(sequence, out_path, force: bool = False, camera=None, fps: float | None = None,
                 size=(640, 480), hand="builtin", mano_dir: str | None = None,
                 contact_threshold: float = CONTACT_THRESHOLD, frames=None,
                 supersample: int = 2, progress: bool = True, up_axis: str | None = None) -> Path:
    """Render ``sequence`` (a Sequence, a motion-file path or a :class:`Scene`) to .mp4 / .gif.

    Args:
        camera: preset name, 'az,el[,dist]' string or tuple (see module docstring).
        fps: playback rate (default: the sequence's; frames are not resampled).
        size: (width, height) or 'WxH' of the output; mp4 needs even sizes (rounded up).
        frames: optional frame indices to render (default: all).
    Written atomically (temporary sibling file, then rename); refused if ``out_path`` exists
    unless ``force``.
    """
    import imageio.v2 as imageio

    from hoflow.utils.checks import float_in
    from hoflow.utils.io import check_output_file

    out = check_output_file(out_path, force)
    suffix = out.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise InputError("--out", None, "a .mp4 or .gif file name", got=str(out))
    w, h = _parse_size(size)
    if suffix == ".mp4":
        w, h = w + w % 2, h + h % 2  # yuv420p needs even dimensions
    parse_camera(camera)
    scene = sequence if isinstance(sequence, Scene) else build_scene(
        load_sequences(sequence)[0], hand=hand, mano_dir=mano_dir,
        contact_threshold=contact_threshold, up_axis=up_axis)
    # a GIF stores each frame's delay in 16-bit centiseconds: at most ~655 s; keep it sane
    rate = float_in(scene.fps if fps is None else fps, "--fps", 0.1, 240.0)
    gen = render_frames(scene, (w, h), camera, frames, supersample, progress=progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".tmp-{uuid.uuid4().hex[:8]}-{out.name}"  # keeps the suffix for ffmpeg
    try:
        if suffix == ".mp4":
            with imageio.get_writer(tmp, format="FFMPEG", fps=rate, codec="libx264",
                                    quality=7, macro_block_size=1, pixelformat="yuv420p") as wr:
                for img in gen:
                    wr.append_data(img)
        else:
            import imageio.v3 as iio
            iio.imwrite(tmp, np.stack(list(gen)), extension=".gif", duration=1000.0 / rate,
                        loop=0)
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return out
