"""A primitive stand-in hand for metric tests: no dependency on the hand models."""

import torch
import trimesh

from hoflow.hands.base import HandModel, HandOutput

R_HAND = 0.03


class SphereHand(HandModel):
    """A 'hand' that is a sphere of radius 3 cm centred at ``transl`` (pose ignored)."""

    def __init__(self, side="right"):
        super().__init__()
        s = trimesh.creation.icosphere(subdivisions=3, radius=R_HAND)
        self.side = side
        self.register_buffer("faces", torch.as_tensor(s.faces, dtype=torch.long))
        self.register_buffer("rest_vertices", torch.as_tensor(s.vertices, dtype=torch.float32))
        self.register_buffer("rest_joints", torch.zeros(16, 3))

    def forward(self, global_orient, hand_pose, transl=None, betas=None):
        v = self.rest_vertices[None] + transl[:, None]
        j = transl[:, None].expand(-1, 16, 3)
        return HandOutput(v, j, torch.cat([j, v[:, :5]], 1)[:, :21],
                          torch.eye(4).expand(len(v), 16, 4, 4))
