"""A tiny data store (16 frames, two objects, a few sequences) for the training-command tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.data.store import StoreWriter, record_from_sequence
from hoflow.config import TrainConfig

F = 16   # frames: the tiny VAE preset's length (a multiple of 4)


def tiny_sequence(k: int, obj: ObjectInfo, left: bool = False) -> Sequence:
    """A smooth synthetic motion of ``obj``: rotating / translating object, hand(s) near it."""
    rng = np.random.default_rng(k)
    t = np.linspace(0, 1, F)[:, None]
    pose = np.tile(np.eye(4, dtype=np.float32), (F, 1, 1))
    pose[:, :3, :3] = Rotation.from_rotvec(t * rng.normal(size=3) * 0.5).as_matrix()
    pose[:, :3, 3] = t * rng.normal(size=3) * 0.1 + np.array([0, 0, 0.05])

    def hand(sign: float) -> HandParams:
        go = np.tile(rng.normal(size=3) * 0.3, (F, 1))
        hp = np.tile(np.abs(rng.normal(size=45)) * 0.2, (F, 1)) * t
        tr = pose[:, :3, 3] + np.array([sign * 0.08, 0.0, 0.02])
        return HandParams(go, hp, tr, hand_model="builtin")
    hands = {"right": hand(1.0)}
    if left:
        hands["left"] = hand(-1.0)
    return Sequence(fps=20.0, text=("lift the " if k % 2 else "pass the ") + obj.name,
                    object=obj, object_pose=pose, hands=hands)


def write_tiny_store(path: Path, train: int = 6, test: int = 2) -> Path:
    """A store of ``train`` + ``test`` sequences (one of them two-handed) at ``path``."""
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.035)
    objs = [ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0),
            ObjectInfo.from_mesh("ball", ball.vertices, ball.faces, seed=1)]
    w = StoreWriter(path, dataset="test", frames=F, shard_size=8)
    for k in range(train):
        w.add("train", record_from_sequence(tiny_sequence(k, objs[k % 2], left=(k == 3))))
    for k in range(train, train + test):
        w.add("test", record_from_sequence(tiny_sequence(k, objs[k % 2])))
    w.close()
    return path


def tiny_train_config(steps: int = 2, seed: int = 0, **kw) -> TrainConfig:
    """A few CPU steps, one checkpoint at the end (``ckpt_every`` overridable)."""
    base = dict(max_steps=steps, batch_size=4, lr=1e-3, min_lr=1e-4, warmup_steps=1,
                ckpt_every=steps, log_every=1, device="cpu", seed=seed)
    return TrainConfig(**{**base, **kw})
