"""What the grasp search needs to know about a hand model: :class:`GraspHand`.

Derived once per model (built-in or MANO) from its rest joints, joint limits and a few forward
passes: the palm frame, which vertices each finger moves, the finger closing paths (one per
long finger, several thumb paths toward different opposition targets) and the finger vertices
tabulated along every path, so :class:`hoflow.synth.grasp.GraspSampler` reads any per-finger
combination of closure levels without another forward pass.
"""

from __future__ import annotations

import numpy as np
import torch

from hoflow.hands.base import HandModel

FINGERS = ("thumb", "index", "middle", "ring", "pinky")
# MANO joint slots (1..15) of each finger, in FINGERS order; hand_pose index = 3*(slot-1)+c.
FINGER_SLOTS = {"thumb": (13, 14, 15), "index": (1, 2, 3), "middle": (4, 5, 6),
                "ring": (10, 11, 12), "pinky": (7, 8, 9)}
CLOSE_FRACTION = 0.9      # full closure = this fraction of the joint-limit flexion bound


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 3) scaled to unit length along the last axis."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _slots(f: str) -> list[int]:
    return [3 * (s - 1) + c for s in FINGER_SLOTS[f] for c in range(3)]


class GraspHand:
    """Grasp-relevant facts about one hand model (numpy, rest-hand coordinates, metres).

    Attributes:
        palm_center (3,), palm_normal (3,) unit (direction the palm faces),
        finger_dir (3,) unit (wrist -> middle knuckle), lateral (3,) unit (little-finger ->
        index-finger side, across finger_dir), groups: finger name -> vertex indices,
        open_pose (45,), paths: finger name -> (P,45) pose changes of a full closure (one path
        per long finger, several thumb paths toward different opposition targets),
        tables: finger name -> (P, LEVELS, |group|, 3) float32 group vertices along each path,
        j0 (3,) rest wrist.
    """

    LEVELS = 121            # closure levels tabulated per path (step 1/120)
    COARSE_STEP = 10        # the search's first pass looks at every 10th level

    def __init__(self, hand: HandModel):
        self.hand = hand.eval()
        self.side = hand.side
        J = hand.rest_joints.detach().cpu().double().numpy()
        self.j0 = J[0].copy()
        d = unit(J[4] - J[0])
        lat = J[1] - J[7]                                   # index knuckle - pinky knuckle
        lat = unit(lat - (lat @ d) * d)
        # In a right hand, (toward thumb side) x (finger direction) is the palm direction.
        self.palm_normal = unit(np.cross(lat, d)) * (1.0 if self.side == "right" else -1.0)
        self.finger_dir = d
        self.lateral = lat
        self.open_pose = np.zeros(45)
        limits = hand.joint_limits.detach().cpu().double().numpy()   # (15,3,2)
        self.paths = {f: self._finger_closure(f, limits)[None] for f in FINGERS[1:]}
        # Palm centre: the palmar-most vertices of the palm proper (between the wrist and the
        # knuckles, between the pinky and index knuckles), which no long finger moves.
        rest = self.forward(self.open_pose[None])[0]
        moved4 = np.stack([np.linalg.norm(self.forward(self.paths[f])[0] - rest, axis=1)
                           for f in FINGERS[1:]]).max(0)
        along, side = (rest - J[0]) @ d, (rest - J[0]) @ lat
        knuckle = (J[[1, 4, 7, 10]] - J[0]) @ d
        lat_lo, lat_hi = sorted(((J[[1, 7]] - J[0]) @ lat).tolist())
        palm_side = (rest - J[0]) @ self.palm_normal
        proper = (moved4 < 0.002) & (along > 0.02) & (along < knuckle.min()) & \
            (side > lat_lo) & (side < lat_hi)
        centre = rest[proper].mean(0)
        self.palm_center = centre + (np.percentile(palm_side[proper], 80) -
                                     (centre - J[0]) @ self.palm_normal) * self.palm_normal
        self.paths["thumb"] = self._thumb_closures(limits)
        # Vertex groups: which vertices move when each finger closes (alone).
        base = self.forward(self.open_pose[None])[0]
        moved = np.stack([np.linalg.norm(self.forward(self.open_pose + self.paths[f][-1:])[0]
                                         - base, axis=1) for f in FINGERS])       # (5,V)
        owner = moved.argmax(0)
        self.groups = {f: np.flatnonzero((owner == i) & (moved[i] > 0.002))
                       for i, f in enumerate(FINGERS)}
        self.open_vertices = base
        # Contact pads: the distal part of each finger (within 4.5 cm of its tip). A touch of
        # the thenar / knuckles stops a finger but does not count as a finger contact.
        tip_ids = hand.tip_vertex_ids.cpu().numpy()
        self.pads = {f: np.linalg.norm(base[self.groups[f]] - base[tip_ids[i]], axis=1) < 0.045
                     for i, f in enumerate(FINGERS)}
        # Tabulate every path: fingers are independent chains, so any per-finger combination
        # of levels is read from these tables without another forward pass.
        lv = np.linspace(0.0, 1.0, self.LEVELS)
        self.tables = {}
        for f in FINGERS:
            poses = self.open_pose + lv[None, :, None] * self.paths[f][:, None, :]  # (P,L,45)
            v = self.forward(poses.reshape(-1, 45))[:, self.groups[f]]
            self.tables[f] = v.reshape(len(self.paths[f]), self.LEVELS, -1, 3).astype(np.float32)
        self.coarse_levels = np.arange(0, self.LEVELS, self.COARSE_STEP)
        self.coarse_tables = [np.ascontiguousarray(self.tables[f][k][self.coarse_levels, ::2])
                              for f in FINGERS for k in range(len(self.paths[f]))]

    @classmethod
    def mirrored(cls, other: "GraspHand", hand: HandModel, tol: float = 1e-4) -> "GraspHand":
        """The other side's GraspHand as the x -> -x mirror image of ``other`` (built for the
        opposite hand): every derived fact is mirrored (points ``x -> -x``, poses per joint
        axis-angle ``(x, -y, -z)``, :mod:`hoflow.hands.mirror`), so left-hand grasps follow
        exactly the right hand's distribution. ``hand`` must be the mirror model (the built-in
        left hand; MANO's zero-beta pair): its open hand is checked against the mirrored one
        (``tol`` metres), else the facts are derived from ``hand`` itself."""
        from hoflow.hands.mirror import mirror_axis_angle
        if hand.side == other.side:
            raise ValueError(f"mirrored: {hand.side!r} hand for a {other.side!r} GraspHand")
        m = np.array([-1.0, 1.0, 1.0])

        def pose(p):
            return mirror_axis_angle(p.reshape(p.shape[:-1] + (15, 3))).reshape(p.shape)

        g = cls.__new__(cls)
        g.hand, g.side = hand.eval(), hand.side
        g.j0, g.palm_center = other.j0 * m, other.palm_center * m
        g.palm_normal, g.finger_dir, g.lateral = (other.palm_normal * m, other.finger_dir * m,
                                                  other.lateral * m)
        g.open_pose = pose(other.open_pose)
        g.paths = {f: pose(p) for f, p in other.paths.items()}
        g.groups, g.pads = other.groups, other.pads
        g.open_vertices = other.open_vertices * m
        g.tables = {f: (t * m.astype(np.float32)) for f, t in other.tables.items()}
        g.coarse_levels = other.coarse_levels
        g.coarse_tables = [np.ascontiguousarray(t * m.astype(np.float32))
                           for t in other.coarse_tables]
        err = np.abs(g.forward(g.open_pose[None])[0] - g.open_vertices).max()
        closed = g.forward((g.open_pose + g.paths["index"][0])[None])[0]
        err = max(err, np.abs(closed - m * other.forward(
            (other.open_pose + other.paths["index"][0])[None])[0]).max())
        return g if err <= tol else cls(hand)

    # -- forward helpers ---------------------------------------------------------------------
    @torch.no_grad()
    def forward(self, hand_pose: np.ndarray) -> np.ndarray:
        """(B,45) absolute finger pose -> (B,V,3) rest-hand-coordinate vertices (float64)."""
        dev = self.hand.rest_joints.device
        hp = torch.as_tensor(np.asarray(hand_pose), dtype=torch.float32, device=dev)
        b = hp.shape[0]
        out = self.hand(torch.zeros(b, 3, device=dev), hp, torch.zeros(b, 3, device=dev))
        return out.vertices.double().cpu().numpy()

    def pose_at(self, levels: np.ndarray, thumb_path: int = 0) -> np.ndarray:
        """(5,) per-finger closure levels in [0,1] (FINGERS order) -> (45,) hand_pose."""
        pose = self.open_pose.copy()
        for i, f in enumerate(FINGERS):
            pose += levels[i] * self.paths[f][thumb_path if f == "thumb" else 0]
        return pose

    # -- closing directions ------------------------------------------------------------------
    def _finger_closure(self, f: str, limits: np.ndarray) -> np.ndarray:
        """Full flexion of a long finger: per joint, the joint-limit bound of its widest
        axis-angle component, signed so the fingertip moves toward the palm."""
        delta = np.zeros(45)
        for s in FINGER_SLOTS[f]:
            lim = limits[s - 1]
            c = int(np.argmax(lim[:, 1] - lim[:, 0]))
            probe = np.zeros(45)
            probe[3 * (s - 1) + c] = 0.3
            tip_move = self._tip(probe, f) - self._tip(np.zeros(45), f)
            sign = 1.0 if tip_move @ self.palm_normal > 0 else -1.0
            bound = lim[c, 1] if sign > 0 else lim[c, 0]
            delta[3 * (s - 1) + c] = CLOSE_FRACTION * bound
        return delta

    def _thumb_closures(self, limits: np.ndarray, num: int = 1024) -> np.ndarray:
        """Choose the open thumb pose and the thumb closure paths (P,45).

        Open thumb: abducted 3 cm sideways (away from the index) and 1 cm to the back of the
        hand, so the open hand can lay its palm on a surface. Closure targets for the thumb
        tip: (a) between the index and middle fingertips closed to 0.45 / 0.75 (opposition
        across the palm), (b) 3-6 cm in front of the palm centre, 2-4.5 cm toward the thumb
        side and 3 cm toward the wrist (the thumb wraps the side of an object held against the
        palm, opposite the curled fingers).
        Each target takes the seeded random thumb pose within the joint limits whose tip lands
        closest (preferring small rotations); a path is that pose minus the open thumb pose.
        Sets ``self.open_pose``'s thumb slots."""
        rng = np.random.default_rng(12345)
        lim = limits[12:15]                                           # thumb1..3 (3,3,2)
        cand = rng.uniform(lim[..., 0], lim[..., 1], size=(num, 3, 3)).reshape(num, 9)
        cand[0] = 0.0                                                 # the flat thumb
        poses = np.zeros((num, 45))
        poses[:, _slots("thumb")] = cand
        tips = self.hand.tip_vertex_ids.cpu().numpy()
        tip = self.forward(poses)[:, tips[0]]
        rest = self.forward(np.zeros((1, 45)))[0]
        lateral = unit(np.cross(self.finger_dir, self.palm_normal)) * \
            (1.0 if self.side == "right" else -1.0)                   # toward the thumb side
        if (rest[tips[0]] - rest[tips[1]]) @ lateral < 0:
            lateral = -lateral

        def best(target):
            cost = np.linalg.norm(tip - target, axis=1) + 0.004 * np.linalg.norm(cand, axis=1)
            return cand[int(np.argmin(cost))]

        open_thumb = best(rest[tips[0]] + 0.03 * lateral - 0.01 * self.palm_normal)
        self.open_pose[_slots("thumb")] = open_thumb
        targets = []
        for c in (0.45, 0.75):
            half = c * (self.paths["index"][0] + self.paths["middle"][0])
            v = self.forward(half[None])[0]
            targets.append(0.5 * (v[tips[1]] + v[tips[2]]))
        for depth in (0.03, 0.06):
            for side in (0.02, 0.045):
                targets.append(self.palm_center + depth * self.palm_normal + side * lateral
                               - 0.03 * self.finger_dir)
        out = []
        for target in targets:
            delta = np.zeros(45)
            delta[_slots("thumb")] = best(target) - open_thumb
            out.append(delta)
        return np.stack(out)

    def _tip(self, pose: np.ndarray, f: str) -> np.ndarray:
        tips = self.hand.tip_vertex_ids.cpu().numpy()
        return self.forward(pose[None])[0, tips[FINGERS.index(f)]]
