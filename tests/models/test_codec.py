"""The token codec (hoflow.models.codec) and the descriptor channel layout (hoflow.models.features):
both hands through one mirroring path, the latent and pose variants, missing-hand duplication,
and the named channel slices against what ``compute_features`` actually writes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hoflow.config import get_vae_config
from hoflow.hands import load_hand
from hoflow.hands.mirror import mirror_hand_params
from hoflow.models import codec
from hoflow.models import features as F
from hoflow.models.vae import build_vae
from hoflow.rotations import axis_angle_to_matrix, make_rigid

B, N = 2, 8


def _right_batch(seed: int = 0) -> dict:
    """A right-hand batch in the HandItems format (object_rot / object_transl)."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s, scale=1.0: torch.randn(*s, generator=g) * scale  # noqa: E731
    return {"object_rot": axis_angle_to_matrix(r(B, N, 3, scale=0.6)),
            "object_transl": r(B, N, 3, scale=0.2),
            "object_points": r(B, 32, 3, scale=0.04),
            "right_global_orient": r(B, N, 3, scale=0.7),
            "right_hand_pose": r(B, N, 45, scale=0.3),
            "right_transl": r(B, N, 3, scale=0.2),
            "right_betas": torch.zeros(B, 10)}


# ------------------------------------------------------------------ channel layout
def test_named_channels_match_the_descriptors():
    hand = load_hand("builtin", side="right")
    b = _right_batch(1)
    pose = make_rigid(b["object_rot"], b["object_transl"])
    f = F.compute_features(hand, pose, b["object_points"], b["right_global_orient"],
                           b["right_hand_pose"], b["right_transl"], b["right_betas"], "full")
    assert torch.equal(f.object[..., F.OBJECT_TRANSL], f.object_pose[..., :3, 3])
    assert torch.equal(f.hand[..., F.HAND_TRANSL_REL], f.transl_rel)
    assert torch.equal(f.hand_target[..., F.HAND_TRANSL_REL], f.transl_rel)
    assert torch.equal(f.hand[..., F.HAND_ROT], f.hand_target[..., F.HAND_ROT])
    # root-relative object translation and the per-joint object translations: posed joint
    # frames of the scene-frame hand
    out = hand(f.global_orient.reshape(-1, 3), b["right_hand_pose"].reshape(-1, 45),
               (f.transl_rel + f.object_pose[..., :3, 3]).reshape(-1, 3))
    T = out.joint_transforms.reshape(B, N, -1, 4, 4)
    t_o = f.object_pose[..., :3, 3]
    torch.testing.assert_close(f.hand[..., F.HAND_ROOT_REL], t_o - T[..., 0, :3, 3],
                               rtol=1e-5, atol=1e-5)
    for j in (0, 7, 15):
        want = (T[..., j, :3, :3].transpose(-1, -2) @ (t_o - T[..., j, :3, 3])[..., None])[..., 0]
        torch.testing.assert_close(f.hand[..., F.hand_local_transl(j)], want,
                                   rtol=1e-5, atol=1e-5)


def test_translation_channels_are_the_old_offsets():
    """The VAE's decimetre scaling covers exactly the channels it did when they were written
    as numbers (object 6:9; hand 96:102 and 102 + 9 i + 6 : 102 + 9 i + 9)."""
    def covered(width, channels):
        m = np.zeros(width, bool)
        for sl in channels:
            m[sl] = True
        return set(np.nonzero(m)[0])
    assert covered(F.OBJECT_DIM, F.OBJECT_TRANSL_CHANNELS) == set(range(6, 9))
    old = set(range(96, 102)) | {108 + 9 * i + k for i in range(16) for k in range(3)}
    assert covered(F.HAND_DIM, F.HAND_TRANSL_CHANNELS) == old
    assert covered(F.HAND_TARGET_DIM, F.HAND_TARGET_TRANSL_CHANNELS) == set(range(96, 99))
    assert F.HAND_LOCAL_START + 16 * F.HAND_LOCAL_WIDTH == F.HAND_DIM


# ------------------------------------------------------------------ shared pieces
def test_join_hands_duplicates_a_missing_hand():
    r = np.full((3, 2, 4), 1.0, np.float32)
    lft = np.full((3, 2, 4), 2.0, np.float32)
    has_r = np.array([True, False, True])
    has_l = np.array([True, True, False])
    out = codec.join_hands(r, lft, has_r, has_l)
    assert out.shape == (3, 2, 8) and out.dtype == np.float32
    assert (out[0, :, :4] == 1).all() and (out[0, :, 4:] == 2).all()     # both present
    assert (out[1] == 2).all()                                          # right missing
    assert (out[2] == 1).all()                                          # left missing


def test_pose_codec_round_trip_and_left_mirroring():
    """Pose tokens decode to the scene-frame motion they were made from; a left slot holding
    the mirrored right hand decodes to the mirror image of the right hand."""
    b = _right_batch(2)
    t = codec.pose_targets(b).numpy()                                    # (B, N, 108)
    assert t.shape == (B, N, codec.FRAME_DIM)
    frames = codec.join_hands(t, t, np.ones(B, bool), np.zeros(B, bool))
    tokens = torch.from_numpy(codec.pose_tokens_from_frames(frames))
    assert tokens.shape == (B, N // codec.FRAMES_PER_TOKEN, 864)
    dec = codec.decode_pose_tokens(tokens, ("right", "left"))
    shift = b["object_transl"][:, :1]
    torch.testing.assert_close(dec["object_pose"][..., :3, 3], b["object_transl"] - shift,
                               rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(dec["right"]["transl"], b["right_transl"] - shift,
                               rtol=1e-5, atol=1e-5)
    go, hp, tr = mirror_hand_params(dec["right"]["global_orient"], dec["right"]["hand_pose"],
                                    dec["right"]["transl"] - dec["object_pose"][..., :3, 3])
    torch.testing.assert_close(dec["left"]["global_orient"], go, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(dec["left"]["hand_pose"], hp, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(dec["left"]["transl"], tr + dec["object_pose"][..., :3, 3],
                               rtol=1e-6, atol=1e-6)
    assert set(codec.decode_pose_tokens(tokens)) == {"object_pose", "right"}
    assert torch.equal(codec.decode_motion(tokens, None, ("right",))["right"]["transl"],
                       dec["right"]["transl"])


def test_latent_codec_encodes_mu_and_decodes_left_through_the_same_mirroring():
    torch.manual_seed(0)
    vae = build_vae(get_vae_config("tiny", frames=N), "builtin").eval()
    b = _right_batch(3)
    z = codec.encode_latents(vae, b)
    mu_o, _, mu_h, _ = vae.encode(b)
    assert torch.equal(z, torch.cat([mu_o, mu_h], -1))
    Z = vae.cfg.latent_dim
    assert z.shape == (B, N // codec.FRAMES_PER_TOKEN, 2 * Z)
    tokens = torch.cat([z, z], -1)                          # left slots = the right's code
    calls = []
    decode = vae.decode
    vae.decode = lambda *a: calls.append(1) or decode(*a)   # count decoder runs
    right_only = codec.decode_tokens(vae, tokens)
    assert len(calls) == 1 and set(right_only) == {"object_pose", "right"}
    both = codec.decode_motion(tokens, vae, ("right", "left"))
    assert len(calls) == 3
    for k in codec.MOTION_KEYS:
        assert torch.equal(both["right"][k], right_only["right"][k])
    rel = both["right"]["transl"] - both["object_pose"][..., :3, 3]
    go, hp, tr = mirror_hand_params(both["right"]["global_orient"], both["right"]["hand_pose"],
                                    rel)
    torch.testing.assert_close(both["left"]["global_orient"], go, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(both["left"]["hand_pose"], hp, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(both["left"]["transl"], tr + both["object_pose"][..., :3, 3],
                               rtol=1e-5, atol=1e-5)
