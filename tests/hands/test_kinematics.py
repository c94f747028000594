"""HandModel.kinematics (joints only, no skinning) equals forward() for every model."""

import torch


def _models(tmp_path):
    from fixtures.mano_fixture import write_fake_mano

    from hoflow.hands import load_hand
    from hoflow.hands.mano import MANO

    out = []
    for side in ("right", "left"):
        p = tmp_path / f"MANO_{side.upper()}.pkl"
        write_fake_mano(p, side=side, seed=1)
        out.append(MANO.from_pickle(p, side=side, flat_hand_mean=True))
        out.append(load_hand("builtin", side=side))
    return out


def test_kinematics_equals_forward(tmp_path):
    g = torch.Generator().manual_seed(0)
    for model in _models(tmp_path):
        B = 5
        go, hp = torch.randn(B, 3, generator=g) * 0.5, torch.randn(B, 45, generator=g) * 0.3
        tr, betas = torch.randn(B, 3, generator=g) * 0.1, torch.randn(B, 10, generator=g)
        for b in (None, betas):
            out = model(go, hp, tr, b)
            j, T = model.kinematics(go, hp, tr, b)
            torch.testing.assert_close(j, out.joints, atol=1e-6, rtol=0)
            torch.testing.assert_close(T, out.joint_transforms, atol=1e-6, rtol=0)
