"""Export a motion to animated glTF (.glb) or to a per-frame OBJ sequence.

glTF (:func:`export_glb`), for Blender and other tools:

* node ``hoflow_root`` rotates the motion's up axis onto glTF's +Y (for z-up data a -90 degree
  rotation about X); every other node lives in the motion's own world frame below it, so
  their animated values are exactly the motion file's numbers (metres, seconds);
* node ``object``: the canonical object mesh, animated ``translation`` + ``rotation``
  (unit quaternion x,y,z,w; sign-continuous for slerp) = the world-from-object pose per frame;
* node ``<side>_hand``: the hand mesh at frame 0 with N-1 morph targets (frame k - frame 0,
  k = 1..N-1) and a ``weights`` channel that is one-hot on target k-1 at time k / fps (all
  zero at frame 0): linear interpolation between keyframes blends neighbouring frames. Each
  hand has its own material in its base colour (:data:`hoflow.viz.scene.HAND_RGB`): ``skin``
  for the right hand, ``skin_left`` for the left (added only when a left hand is there).

MANO parameters are not exported (tools cannot use them); they stay in the motion file.

OBJ (:func:`export_obj_sequence`): a folder with ``frame_00000.obj`` ... one file per frame
holding the object (``o object``) and each hand (``o right_hand`` / ``o left_hand``) as world
vertices, plus ``faces`` per part (1-based OBJ indices). A new folder appears whole (written
as a hidden sibling, then renamed). Into an existing folder (``force``) the frames are written
in a hidden subfolder and then moved in: ``force`` replaces only hoflow's own frame files
(older frames past the new last one are removed too) and never touches any other file.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from hoflow.errors import InputError, OutputExistsError
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.viz.scene import Scene, build_scene, hand_rgb, load_sequences

__all__ = ["export_glb", "export_obj_sequence", "up_to_y_quaternion"]

_UP_TO_Y = {  # glTF is +Y up: rotation (x, y, z, w) taking the motion's up axis onto +Y
    "y": [0.0, 0.0, 0.0, 1.0],
    "z": [-np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)],   # -90 deg about X: z -> y, y -> -z
    "x": [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)],    # +90 deg about Z: x -> y
}
SKIN_RGBA = [*hand_rgb("right").tolist(), 1.0]
OBJECT_RGBA = [0.50, 0.65, 0.81, 1.0]


def up_to_y_quaternion(up_axis: str) -> list[float]:
    """The (x,y,z,w) root rotation that maps ``up_axis`` onto glTF's +Y."""
    return list(_UP_TO_Y[up_axis])


def _scene(sequence, hand, mano_dir, up_axis) -> Scene:
    if isinstance(sequence, Scene):
        return sequence
    return build_scene(load_sequences(sequence)[0], hand=hand, mano_dir=mano_dir,
                       contact_threshold=CONTACT_THRESHOLD, up_axis=up_axis)


def _quaternions(R: np.ndarray) -> np.ndarray:
    """(N,3,3) rotations -> (N,4) x,y,z,w unit quaternions, sign-continuous over frames."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R.astype(np.float64)).as_quat()  # scipy order: x, y, z, w
    for i in range(1, len(q)):  # q and -q are the same rotation; keep neighbours close
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    return q.astype(np.float32)


# --------------------------------------------------------------------------- glTF

class _Blob:
    """Accumulates the binary buffer, buffer views and accessors of a glTF file."""

    def __init__(self, gl):
        self.gl, self.data = gl, bytearray()

    def add(self, arr: np.ndarray, kind: str, target: int | None = None,
            minmax: bool = False) -> int:
        import pygltflib as G

        arr = np.ascontiguousarray(arr)
        while len(self.data) % 4:
            self.data.append(0)
        view = G.BufferView(buffer=0, byteOffset=len(self.data), byteLength=arr.nbytes,
                            target=target)
        self.data.extend(arr.tobytes())
        self.gl.bufferViews.append(view)
        ctype = {np.dtype("float32"): G.FLOAT, np.dtype("uint32"): G.UNSIGNED_INT}[arr.dtype]
        count = arr.shape[0] if kind != "SCALAR" or arr.ndim == 1 else arr.size
        acc = G.Accessor(bufferView=len(self.gl.bufferViews) - 1, componentType=ctype,
                         count=int(count), type=kind)
        if minmax:
            flat = arr.reshape(count, -1)
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.gl.accessors.append(acc)
        return len(self.gl.accessors) - 1


def export_glb(sequence, out_path, force: bool = False, hand="builtin",
               mano_dir: str | None = None, up_axis: str | None = None) -> Path:
    """Write an animated binary glTF of ``sequence`` (Sequence, motion-file path or Scene).

    See the module docstring for the node layout. Written atomically; refused if
    ``out_path`` exists unless ``force``.
    """
    import pygltflib as G

    from hoflow.utils.io import atomic_write_bytes, check_output_file

    out = check_output_file(out_path, force)
    if out.suffix.lower() != ".glb":
        raise InputError("--out", None, "a .glb file name", got=str(out))
    sc = _scene(sequence, hand, mano_dir, up_axis)
    n = sc.num_frames
    gl = G.GLTF2(asset=G.Asset(generator="hoflow", version="2.0"))
    gl.bufferViews, gl.accessors, gl.meshes, gl.nodes, gl.materials = [], [], [], [], []
    blob = _Blob(gl)
    mats = [("object", OBJECT_RGBA), ("skin", SKIN_RGBA)]
    if any(h.side == "left" for h in sc.hands):
        mats.append(("skin_left", [*hand_rgb("left").tolist(), 1.0]))
    material = {"right": 1, "left": len(mats) - 1}
    for name, rgba in mats:
        gl.materials.append(G.Material(name=name, doubleSided=True,
                                       pbrMetallicRoughness=G.PbrMetallicRoughness(
                                           baseColorFactor=rgba, metallicFactor=0.0,
                                           roughnessFactor=0.6)))
    times = blob.add(np.arange(n, dtype=np.float32) / np.float32(sc.fps), "SCALAR", minmax=True)
    samplers, channels = [], []

    # object: static canonical mesh, animated rigid pose
    pos = blob.add(sc.object_vertices.astype(np.float32), "VEC3", G.ARRAY_BUFFER, minmax=True)
    idx = blob.add(sc.object_faces.astype(np.uint32).reshape(-1), "SCALAR", G.ELEMENT_ARRAY_BUFFER)
    gl.meshes.append(G.Mesh(name="object", primitives=[G.Primitive(
        attributes=G.Attributes(POSITION=pos), indices=idx, material=0)]))
    gl.nodes.append(G.Node(name="object", mesh=0))
    obj_node = 1  # node 0 is the root, added below
    t_acc = blob.add(sc.object_pose[:, :3, 3].astype(np.float32), "VEC3")
    r_acc = blob.add(_quaternions(sc.object_pose[:, :3, :3]), "VEC4")
    for path, acc in (("translation", t_acc), ("rotation", r_acc)):
        samplers.append(G.AnimationSampler(input=times, output=acc, interpolation="LINEAR"))
        target = G.AnimationChannelTarget(node=obj_node, path=path)
        channels.append(G.AnimationChannel(sampler=len(samplers) - 1, target=target))

    # hands: frame-0 mesh + one morph target per later frame, one-hot weights over time
    for h in sc.hands:
        base = h.vertices[0].astype(np.float32)
        pos = blob.add(base, "VEC3", G.ARRAY_BUFFER, minmax=True)
        idx = blob.add(h.faces.astype(np.uint32).reshape(-1), "SCALAR", G.ELEMENT_ARRAY_BUFFER)
        targets = [{"POSITION": blob.add((h.vertices[k] - base).astype(np.float32), "VEC3",
                                         G.ARRAY_BUFFER, minmax=True)} for k in range(1, n)]
        gl.meshes.append(G.Mesh(name=f"{h.side}_hand", weights=[0.0] * (n - 1) or None,
                                primitives=[G.Primitive(attributes=G.Attributes(POSITION=pos),
                                                        indices=idx,
                                                        material=material.get(h.side, 1),
                                                        targets=targets or None)]))
        gl.nodes.append(G.Node(name=f"{h.side}_hand", mesh=len(gl.meshes) - 1))
        if n > 1:
            w = np.zeros((n, n - 1), np.float32)
            w[np.arange(1, n), np.arange(n - 1)] = 1.0
            acc = blob.add(w.reshape(-1), "SCALAR")
            samplers.append(G.AnimationSampler(input=times, output=acc, interpolation="LINEAR"))
            # node index len(gl.nodes): this hand's index once the root is inserted at 0
            target = G.AnimationChannelTarget(node=len(gl.nodes), path="weights")
            channels.append(G.AnimationChannel(sampler=len(samplers) - 1, target=target))

    children = list(range(1, len(gl.nodes) + 1))
    gl.nodes.insert(0, G.Node(name="hoflow_root", rotation=up_to_y_quaternion(sc.up_axis),
                              children=children))
    gl.scenes = [G.Scene(name=sc.title or "hoflow", nodes=[0])]
    gl.scene = 0
    if n > 1:
        gl.animations = [G.Animation(name="motion", samplers=samplers, channels=channels)]
    gl.buffers = [G.Buffer(byteLength=len(blob.data))]
    gl.extras = {"hoflow": {"text": sc.text, "object": sc.object_name, "fps": sc.fps,
                            "frames": n, "up_axis": sc.up_axis,
                            "note": "MANO parameters stay in the motion file"}}
    gl.set_binary_blob(bytes(blob.data))
    return atomic_write_bytes(out, b"".join(gl.save_to_bytes()), force=force)


# --------------------------------------------------------------------------- OBJ sequence

def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _obj_text(parts: list[tuple[str, np.ndarray, np.ndarray]], header: str) -> str:
    lines, off = [header], 1
    for name, v, f in parts:
        lines.append(f"o {name}")
        lines.append("\n".join("v {:.6f} {:.6f} {:.6f}".format(*p) for p in v.tolist()))
        lines.append("\n".join("f {} {} {}".format(*t) for t in (f + off).tolist()))
        off += len(v)
    return "\n".join(lines) + "\n"


def export_obj_sequence(sequence, out_dir, force: bool = False, hand="builtin",
                        mano_dir: str | None = None, up_axis: str | None = None,
                        progress: bool = False) -> Path:
    """Write ``out_dir/frame_%05d.obj`` (world vertices, metres), one file per frame.

    A new folder appears whole (a temporary sibling folder renamed at the end). An existing
    non-empty ``out_dir`` is refused unless ``force``; with ``force`` only hoflow's frame files
    in it are replaced (see the module docstring), other files stay as they are.
    """
    from hoflow.utils.io import check_output_dir, check_replaceable, is_hoflow_output

    out = Path(out_dir)
    check_output_dir(out)
    existing = out.is_dir()
    if existing and any(out.iterdir()) and not force:
        raise OutputExistsError(out)
    sc = _scene(sequence, hand, mano_dir, up_axis)
    names = [f"frame_{k:05d}.obj" for k in range(sc.num_frames)]
    if existing:
        for name in names:  # a file of the user's with a frame's name: refuse, even with force
            check_replaceable(out / name, force=True)
    obj_world = sc.object_world_vertices()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{out.name or 'frames'}.",
                                dir=out if existing else out.parent))
    idx = range(sc.num_frames)
    if progress:
        from tqdm import tqdm
        idx = tqdm(idx, desc="export obj", unit="frame")
    try:
        for k in idx:
            parts = [("object", obj_world[k], sc.object_faces)]
            parts += [(f"{h.side}_hand", h.vertices[k], h.faces) for h in sc.hands]
            header = f"# hoflow frame {k} t={k / sc.fps:.4f} s, metres, {sc.up_axis}-up world"
            (tmp / names[k]).write_text(_obj_text(parts, header))
        if existing:  # move the frames in; then drop older hoflow frames past the last one
            for name in names:
                os.replace(tmp / name, out / name)
            keep = set(names)
            for old in out.glob("frame_*.obj"):
                if old.name not in keep and is_hoflow_output(old):
                    old.unlink()
            tmp.rmdir()
        else:
            os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; use the user's default
            os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
        raise
    return out
