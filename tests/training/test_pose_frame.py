"""R1's pose tokens live in the VAE's scene frame (issue 18, item 2): 'full' by default (the
object's frame-0 pose is the identity), 'translation' selectable, the frame recorded next to
the tokens and in the flow run trained on them.

References are closed-form geometry: the decoded scene-frame object trajectory must be
``T_0^{-1} T_t`` and the decoded hand, posed by the hand model, must be the world hand moved by
``T_0^{-1}`` (vertex for vertex)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hoflow.checkpoints import RunCheckpoint
from hoflow.config import VAEConfig, get_vae_config
from hoflow.data.store import Store
from hoflow.errors import InputError
from hoflow.hands import load_hand
from hoflow.models.codec import decode_pose_tokens
from hoflow.models.vae import build_vae
from hoflow.training.hand_items import HandItems
from hoflow.training.pose_tokens import (POSE_FIELD, encode_pose_store, pose_token_info,
                                         resolve_frame)

from _tiny_store import F, tiny_train_config, write_tiny_store  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_tiny_store(tmp_path_factory.mktemp("poseframe") / "store")


def _decoded(data, split="train"):
    st = Store(data)
    n = len(st.split(split))
    tok = torch.from_numpy(st.split(split).batch(np.arange(n), [POSE_FIELD])[POSE_FIELD])
    return decode_pose_tokens(tok), HandItems(st, split)


def test_default_frame_is_the_vae_default_full(store):
    encode_pose_store(store, progress=False, force=True)
    assert VAEConfig().object_relative == "full"
    assert pose_token_info(store) == {"frame": "full", "hand": "builtin",
                                      "source": "VAEConfig default"}
    dec, items = _decoded(store)
    hand = load_hand("builtin", side="right")
    # right-hand items (side 0) of every sequence: compare with closed-form geometry
    rows = [i for i, (_, side) in enumerate(items.items) if side == 0]
    b = items.__getitems__(rows)
    idx = b["store_index"]
    T = np.zeros((len(rows), F, 4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = b["object_rot"], b["object_transl"], 1.0
    want = np.linalg.inv(T[:, :1]) @ T                                   # T_0^-1 T_t
    got = dec["object_pose"][idx].double().numpy()
    np.testing.assert_allclose(got, want, atol=2e-5)
    np.testing.assert_allclose(got[:, 0], np.broadcast_to(np.eye(4), got[:, 0].shape), atol=1e-5)
    # the decoded hand, posed, is the world hand moved into the object's frame-0 frame
    r = dec["right"]
    n = len(rows) * F
    v_scene = hand(r["global_orient"][idx].reshape(n, 3), r["hand_pose"][idx].reshape(n, 45),
                   r["transl"][idx].reshape(n, 3)).vertices.double().numpy()
    v_world = hand(b["right_global_orient"].reshape(n, 3), b["right_hand_pose"].reshape(n, 45),
                   b["right_transl"].reshape(n, 3)).vertices.double().numpy()
    inv0 = np.repeat(np.linalg.inv(T[:, 0]), F, axis=0)                  # (n,4,4)
    want_v = v_world @ inv0[:, :3, :3].transpose(0, 2, 1) + inv0[:, None, :3, 3]
    assert np.abs(v_scene - want_v).max() < 5e-5                          # metres


def test_same_frame_as_the_vae_features(store):
    """R1's targets equal the default Inter-VAE's own decoder targets, item for item."""
    encode_pose_store(store, progress=False, force=True)
    dec, items = _decoded(store)
    vae = build_vae(get_vae_config("tiny"))
    b = items.__getitems__(list(range(len(items))))
    feats, _, _ = vae.prepare(b)
    tok = torch.from_numpy(Store(store).split("train").batch(
        np.arange(len(Store(store).split("train"))), [POSE_FIELD])[POSE_FIELD])
    frames = tok.reshape(tok.shape[0], F, 2, 108)
    per_item = frames[b["store_index"], :, b["side"]]                    # (items, F, 108)
    torch.testing.assert_close(per_item[..., :9], feats.object, atol=2e-5, rtol=0)
    torch.testing.assert_close(per_item[..., 9:], feats.hand_target, atol=2e-5, rtol=0)


def test_translation_frame_selectable_and_recorded(store):
    encode_pose_store(store, progress=False, force=True, frame="translation")
    assert pose_token_info(store)["frame"] == "translation"
    dec, items = _decoded(store)
    b = items.__getitems__([0])
    t0 = b["object_transl"][:, :1]
    torch.testing.assert_close(dec["object_pose"][:1, :, :3, :3], b["object_rot"])  # axes kept
    torch.testing.assert_close(dec["object_pose"][:1, :, :3, 3], b["object_transl"] - t0,
                               atol=1e-6, rtol=0)
    # a VAE config in force decides the frame; a contradicting --frame is refused
    assert resolve_frame(None, get_vae_config("paper-exact"))[0] == "translation"
    assert resolve_frame(None, get_vae_config("paper"))[0] == "full"
    with pytest.raises(InputError, match="--frame"):
        resolve_frame("full", get_vae_config("paper-exact"))
    with pytest.raises(InputError, match="--frame"):
        resolve_frame("world", None)


def test_legacy_tokens_read_as_translation(tmp_path):
    data = write_tiny_store(tmp_path / "old")
    assert pose_token_info(data) == {"frame": "translation", "hand": None, "source": "legacy"}


def test_flow_run_records_the_pose_frame(store, tmp_path):
    from hoflow.training.flow import train_flow

    encode_pose_store(store, progress=False, force=True)
    train_flow(store, None, tmp_path / "r1", "tiny", train=tiny_train_config(1),
               overrides={"variant": "pose"}, progress=False)
    run = RunCheckpoint.from_file(tmp_path / "r1" / "last.pt")
    assert run.extra["pose_tokens"]["frame"] == "full"


def test_encode_cli_frame_options(store, capsys):
    from hoflow.cli import main

    assert main(["encode", "--pose", "--frame", "translation", "--data", str(store), "--force",
                 "--no-progress"]) == 0
    assert pose_token_info(store)["frame"] == "translation"
    assert main(["encode", "--frame", "full", "--checkpoint", "x.pt", "--data",
                 str(store)]) == 2
    assert "only with --pose" in capsys.readouterr().err


def test_encode_cli_takes_the_frame_of_a_vae_checkpoint(store, tmp_path):
    from hoflow.cli import main
    from hoflow.training.vae import train_vae

    train_vae(store, tmp_path / "vae", "tiny", train=tiny_train_config(1), progress=False,
              overrides={"object_relative": "translation"})
    ck = str(tmp_path / "vae" / "last.pt")
    assert main(["encode", "--pose", "--checkpoint", ck, "--data", str(store), "--force",
                 "--no-progress"]) == 0
    assert pose_token_info(store) == {"frame": "translation", "hand": "builtin",
                                      "source": "vae config 'tiny'"}
    assert main(["encode", "--pose", "--checkpoint", ck, "--frame", "full", "--data",
                 str(store), "--force", "--no-progress"]) == 2     # contradicts the VAE
