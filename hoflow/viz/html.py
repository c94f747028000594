"""A single self-contained HTML viewer page for one or more motion files.

The page inlines everything it needs (works from ``file://`` offline, no CDN): the vendored
three.js bundle (``hoflow/assets/viewer/three.bundle.min.js``, built from the npm package
``three``, see ``BUILD.md`` there), the viewer script ``viewer.js`` and a JSON payload.

Payload encoding (compact: a 160-frame one-hand sample is a few hundred kB):

* hand vertices (N,V,3): quantised to uint16 from the sample's bounding-box minimum with a
  step of max(extent / 65535, 0.05 mm) per axis (invisible, and it halves the page), delta-coded
  frame to frame (mod 2^16), zigzag-mapped (small +-deltas -> small codes), split into a
  low-byte plane followed by a high-byte plane (mostly zeros), gzip, base64;
* contact flags (N,V) bool: ``np.packbits`` (MSB first), gzip, base64;
* object: canonical float32 vertices and uint32 faces, per-frame column-major float32 4x4
  world-from-object poses (three.js ``Matrix4.fromArray`` order), each gzip + base64.

The browser inflates with the built-in ``DecompressionStream('gzip')``.
Page hooks for tests: ``?t=SECONDS`` / ``#t=SECONDS`` (start paused there), ``?sample=K``,
``window.hoflowSeek(t)``, ``window.hoflowReady``, ``<div id="status">`` ("ok ..." or "error: ...").
World frame: the sequences' own (z-up for GRAB/GraspXL/synthetic data; see
:mod:`hoflow.viz.scene`); the ground plane sits 1 mm below the lowest point of all samples.
"""

from __future__ import annotations

import base64
import gzip
import html
import json
import os
from importlib import resources
from pathlib import Path

import numpy as np

from hoflow.errors import InputError
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.viz.scene import Scene, build_scene, hand_rgb, load_sequences, rgb_hex

__all__ = ["write_viewer", "viewer_html", "encode_scene", "quantise_frames"]

ASSET_DIR = "assets/viewer"
QUANT_STEP = 5e-5  # metres: smallest hand-vertex quantisation step in the page


# --------------------------------------------------------------------------- encoding

def _b64gz(arr: np.ndarray) -> str:
    # mtime=0: the same input gives byte-identical pages
    return base64.b64encode(gzip.compress(np.ascontiguousarray(arr).tobytes(), 6, mtime=0)).decode()


def quantise_frames(vertices: np.ndarray, lo: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(N,V,3) metres -> (N,V,3) little-endian uint16 delta codes (frame 0 absolute).

    Decoding: prefix-sum over frames mod 2^16, then ``lo + q * scale`` (per axis).
    """
    q = np.rint((vertices.astype(np.float64) - lo) / scale)
    q = np.clip(q, 0, 65535).astype(np.uint16)
    d = q.copy()
    d[1:] = q[1:] - q[:-1]  # uint16 arithmetic wraps: exactly invertible mod 2^16
    return d.astype("<u2")


def zigzag_planes(deltas: np.ndarray) -> np.ndarray:
    """uint16 wrapped deltas -> uint8 [all low bytes, all high bytes] of their zigzag codes.

    Zigzag of the int16 reading x: (x << 1) ^ (x >> 15), so -1 -> 1, 1 -> 2, -2 -> 3 ...
    Decoding: u -> (u >> 1) ^ -(u & 1), then add to the previous frame mod 2^16.
    """
    x = deltas.astype(np.uint16).view(np.int16).astype(np.int32).reshape(-1)
    z = ((x << 1) ^ (x >> 31)).astype(np.uint16)
    return np.concatenate([(z & 0xFF).astype(np.uint8), (z >> 8).astype(np.uint8)])


def encode_scene(scene: Scene) -> dict:
    """JSON-ready dict of one sample (see the module docstring for the encoding)."""
    bounds = scene.bounds().astype(np.float64)
    lo = bounds[0]
    scale = np.maximum((bounds[1] - bounds[0]) / 65535.0, QUANT_STEP)
    n = scene.num_frames
    hands = []
    for h in scene.hands:
        hands.append({
            "side": h.side, "nv": int(h.vertices.shape[1]), "color": rgb_hex(hand_rgb(h.side)),
            "faces": _b64gz(h.faces.astype("<u4")),
            "verts": _b64gz(zigzag_planes(quantise_frames(h.vertices, lo, scale))),
            "contact": _b64gz(np.packbits(h.contact.reshape(-1))),
            "contact_fraction": float(h.contact.any(axis=1).mean()) if n else 0.0,
        })
    pose_cm = np.transpose(scene.object_pose, (0, 2, 1)).reshape(n, 16)  # column-major
    return {
        "title": scene.title, "text": scene.text, "object_name": scene.object_name,
        "fps": scene.fps, "n": n, "up": scene.up_axis,
        "bounds": bounds.tolist(), "focus": scene.focus_bounds().tolist(),
        "lo": lo.tolist(), "scale": scale.tolist(),
        "hands": hands,
        "object": {"verts": _b64gz(scene.object_vertices.astype("<f4")),
                   "faces": _b64gz(scene.object_faces.astype("<u4")),
                   "pose": _b64gz(pose_cm.astype("<f4"))},
    }


def _asset(name: str) -> str:
    return resources.files("hoflow").joinpath(f"{ASSET_DIR}/{name}").read_text(encoding="utf-8")


def _script_safe(text: str) -> str:
    # an inline <script> ends at the first "</script"; "<\/" means the same inside JS/JSON strings
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


# --------------------------------------------------------------------------- page

_CSS = """
html,body{margin:0;height:100%;overflow:hidden;font:14px/1.35 system-ui,-apple-system,"Segoe UI",
  Roboto,sans-serif;color:#1d2430;background:#eef1f5}
#view{position:absolute;inset:0;width:100%;height:100%;display:block}
#title{position:absolute;left:0;right:0;top:0;padding:12px 18px 10px;pointer-events:none;
  background:linear-gradient(rgba(238,241,245,.95),rgba(238,241,245,0))}
#title-text{font-size:21px;font-weight:650;margin:0}
#subtitle{font-size:12.5px;color:#56627a;margin-top:2px}
#legend{position:absolute;right:16px;top:14px;font-size:12.5px;color:#39455a;
  background:rgba(255,255,255,.8);border-radius:8px;padding:6px 10px}
.sw{display:inline-block;width:11px;height:11px;border-radius:3px;margin:0 5px 0 9px;
  vertical-align:-1px}
#bar{position:absolute;left:12px;right:12px;bottom:12px;display:flex;gap:8px;
  align-items:center;flex-wrap:wrap;background:rgba(255,255,255,.9);border-radius:10px;
  padding:8px 12px;box-shadow:0 1px 6px rgba(20,30,50,.15)}
#bar button{font-size:15px;width:38px;height:30px;border:0;border-radius:7px;background:#2d5fa8;
  color:#fff;cursor:pointer}
#scrub{flex:1;min-width:80px;accent-color:#2d5fa8}
#time{font-variant-numeric:tabular-nums;min-width:120px;color:#39455a;font-size:13px}
#sample{max-width:160px}
#bar select,#bar label{font-size:13px;color:#39455a}
#status{position:absolute;right:18px;top:50px;font-size:11px;color:#8a94a6}
#status.error{color:#b00020;font-size:14px;background:#fff;padding:6px 10px;border-radius:6px}
"""

_BODY = """
<canvas id="view"></canvas>
<div id="title"><h1 id="title-text">{title}</h1><div id="subtitle"></div></div>
<div id="legend">{legend}
<span class="sw" style="background:#e3262b"></span>contact
<span class="sw" style="background:#7fa6cf"></span>object</div>
<div id="bar">
  <button id="play" title="play / pause (space; arrow keys step frames)">&#10074;&#10074;</button>
  <input id="scrub" type="range" min="0" max="1000" step="1" value="0" aria-label="time">
  <span id="time"></span>
  <label>speed <select id="speed"><option value="0.25">0.25x</option><option value="0.5">0.5x
    </option><option value="1" selected>1x</option><option value="2">2x</option></select></label>
  <select id="sample" aria-label="sample"></select>
  <label id="all-label"><input type="checkbox" id="all"> side by side</label>
  <label><input type="checkbox" id="contact" checked> contact</label>
</div>
<div id="status">loading...</div>
"""


def _legend(scenes: list[Scene]) -> str:
    """The legend's hand swatches: "hand" when only right hands are shown, else one swatch
    per side shown ("right hand", "left hand") in that hand's colour."""
    sides = [s for s in ("right", "left") if any(h.side == s for sc in scenes for h in sc.hands)]
    sw = '<span class="sw" style="background:{}"></span>{}'
    if sides in ([], ["right"]):
        return sw.format(rgb_hex(hand_rgb("right")), "hand")
    return "\n".join(sw.format(rgb_hex(hand_rgb(s)), f"{s} hand") for s in sides)


def viewer_html(scenes: list[Scene], hand_model: str = "builtin") -> str:
    """The complete page (a str) for ``scenes`` (one or more samples)."""
    if not scenes:
        raise InputError("viewer", "samples", "at least one sequence", got=0)
    payload = {"format": 1, "hand_model": hand_model,
               "contact_threshold": scenes[0].contact_threshold,
               "samples": [encode_scene(s) for s in scenes]}
    data = _script_safe(json.dumps(payload, separators=(",", ":"), allow_nan=False))
    title = html.escape(scenes[0].title or "hoflow motion")
    return "".join([
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n",
        "<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">\n",
        "<meta name=\"generator\" content=\"hoflow\">\n",
        f"<title>{title} - hoflow viewer</title>\n<style>{_CSS}</style></head><body>",
        _BODY.format(title=title, legend=_legend(scenes)),
        f"<script id=\"hoflow-data\" type=\"application/json\">{data}</script>\n",
        "<!-- three.js (MIT, Copyright 2010-2026 three.js authors), vendored subset -->\n",
        f"<script>{_script_safe(_asset('three.bundle.min.js'))}</script>\n",
        f"<script>{_script_safe(_asset('viewer.js'))}</script>\n</body></html>\n",
    ])


def write_viewer(sequences, out_path: str | os.PathLike, force: bool = False,
                 hand="builtin", titles: list[str] | None = None, mano_dir: str | None = None,
                 contact_threshold: float = CONTACT_THRESHOLD, up_axis: str | None = None,
                 device=None) -> Path:
    """Write the viewer page for ``sequences`` (Sequence objects and/or motion-file paths).

    Args:
        out_path: the .html file (written atomically; refused if it exists unless ``force``).
        hand: 'builtin' | 'mano' | 'auto' or a HandModel (see :func:`build_scene`).
        titles: one title per sequence (default: each prompt).
        contact_threshold: metres (4.5 mm default) for the red contact highlighting.
        up_axis: override every sequence's ``metadata['up_axis']``.
    Returns the written path.
    """
    from hoflow.utils.io import atomic_write_text, check_output_file

    out = check_output_file(out_path, force)
    seqs = load_sequences(sequences)
    if titles is not None and len(titles) != len(seqs):
        raise InputError("titles", None, f"{len(seqs)} titles (one per sequence)", got=len(titles))
    scenes = [build_scene(s, hand=hand, mano_dir=mano_dir, contact_threshold=contact_threshold,
                          title=None if titles is None else titles[i], up_axis=up_axis,
                          device=device) for i, s in enumerate(seqs)]
    ups = {s.up_axis for s in scenes}
    if len(ups) > 1:
        raise InputError("sequences", "up_axis", "the same up axis for every sample shown "
                         "together (pass up_axis=)", got=sorted(ups))
    kind = hand if isinstance(hand, str) else type(hand).__name__
    return atomic_write_text(out, viewer_html(scenes, hand_model=kind), force=force)
