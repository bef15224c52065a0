"""The Franka Panda from ``pybullet_data``: fixed base, end-effector delta control through IK, two fingers.

A control step sets a new end-effector target (the previous *commanded* target plus the action's deltas, so
the command does not drift with tracking error) and runs the physics underneath at 240 Hz, re-solving IK
along the straight line between the old and the new target.

Grasping: like RLBench's and the real robot's soft gripper, an object held between both closing fingers is
fixed to the hand (a constraint created when both fingers touch it while the gripper is commanded closed,
removed when the gripper opens). That keeps grasps reliable and gives "grasped" an exact meaning in the
simulator's state; everything else (pushing, knocking, contact with drawers) is plain physics.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from v2r.files import atomic_file
from v2r.sim.transforms import matrix_from_quat, quat_from_rotvec, quat_mul, top_down

ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
EE_LINK = 11  # panda_grasptarget: the point between the fingertips
HAND_LINK = 8
FINGER_MAX = 0.04  # each finger's travel; fully open = 8 cm between the fingers
HOME_POS = (0.22, -0.3, 0.32)
HOME_YAW = float(np.arctan2(HOME_POS[1], HOME_POS[0]) - np.pi / 2)  # see experts.natural_yaw
REST_POSE = (-0.6, -0.3, 0.0, -2.2, 0.0, 1.9, 0.2)
# Null-space IK gets stuck at joint limits when the posture it is pulled towards is far from the one a pose
# needs. Pointing into the cabinet (approach along +x) needs its own posture, found by a multi-start search
# over the drawer handles; the controller blends between the two by where the gripper points.
REST_FRONT = (0.77, 0.39, 0.78, -1.82, -1.52, 2.47, 0.11)
WORKSPACE = ((0.12, 0.85), (-0.5, 0.6), (0.004, 0.6))  # the commanded target stays inside this box


def lowpoly_urdf() -> str:
    """The Panda URDF of ``pybullet_data`` with its collision meshes as visuals (kinematics, inertia and
    collisions unchanged). TinyRenderer's cost grows with triangles and the visual meshes have ~40× more:
    rendering is most of ``v2r collect``'s time. Written once per machine to the temporary directory."""
    import hashlib
    import os
    import tempfile

    import pybullet_data

    src = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
    text = open(src).read().replace("meshes/visual/", "meshes/collision/")
    text = text.replace("package://meshes/", os.path.join(os.path.dirname(src), "meshes") + "/")
    tag = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = os.path.join(tempfile.gettempdir(), f"v2r-panda-lowpoly-{tag}.urdf")
    if not os.path.isfile(path):
        with atomic_file(path) as tmp:
            tmp.write_text(text)
    return path


# white links, dark wrist and hand, grey fingers: the Panda's own look
LINK_COLOURS = {-1: (0.93, 0.93, 0.93, 1), 0: (0.93, 0.93, 0.93, 1), 1: (0.93, 0.93, 0.93, 1),
                2: (0.93, 0.93, 0.93, 1), 3: (0.93, 0.93, 0.93, 1), 4: (0.93, 0.93, 0.93, 1),
                5: (0.93, 0.93, 0.93, 1), 6: (0.22, 0.22, 0.24, 1), 7: (0.22, 0.22, 0.24, 1),
                8: (0.85, 0.85, 0.87, 1), 9: (0.35, 0.35, 0.37, 1), 10: (0.35, 0.35, 0.37, 1)}


class Panda:
    def __init__(self, client: int, grasp_candidates: list[tuple[int, int]]) -> None:
        """``grasp_candidates``: (body, link) pairs the gripper may grasp (link −1 = the base)."""
        self.client = client
        self.body = p.loadURDF(lowpoly_urdf(), basePosition=(0, 0, 0), useFixedBase=True,
                               flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT, physicsClientId=client)
        for link, rgba in LINK_COLOURS.items():
            p.changeVisualShape(self.body, link, rgbaColor=rgba, physicsClientId=client)
        self.candidates = grasp_candidates
        info = [p.getJointInfo(self.body, j, physicsClientId=client) for j in ARM_JOINTS]
        # null-space IK wants one entry per movable joint, the two fingers included
        self.lower = [i[8] for i in info] + [0.0, 0.0]
        self.upper = [i[9] for i in info] + [FINGER_MAX, FINGER_MAX]
        self.ranges = [u - lo for lo, u in zip(self.lower, self.upper)]
        for j in FINGER_JOINTS:
            p.changeDynamics(self.body, j, lateralFriction=1.5, physicsClientId=client)
        for j, q in zip(ARM_JOINTS, REST_POSE):
            p.resetJointState(self.body, j, q, physicsClientId=client)
        self.target_pos = np.asarray(HOME_POS, dtype=np.float64)
        self.target_quat = top_down(HOME_YAW)
        q = self._ik(self.target_pos, self.target_quat)
        for _ in range(3):  # a few resets polish the IK solution from the rest pose
            for j, v in zip(ARM_JOINTS, q):
                p.resetJointState(self.body, j, v, physicsClientId=client)
            q = self._ik(self.target_pos, self.target_quat)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body, j, FINGER_MAX, physicsClientId=client)
        self.closedness = 0.0
        self._held: tuple[int, int] | None = None  # (body, link) welded to the hand
        self._constraint: int | None = None
        self._apply_joint_targets(q)

    # --- state -------------------------------------------------------------------------------------------
    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = p.getLinkState(self.body, EE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.asarray(s[4]), np.asarray(s[5])

    def grasp_point(self) -> np.ndarray:
        return self.ee_pose()[0]

    def held(self) -> tuple[int, int] | None:
        """The (body, link) the gripper holds, or None."""
        return self._held

    def finger_width(self) -> float:
        return float(sum(p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in FINGER_JOINTS))

    def proprio(self) -> np.ndarray:
        """(8,) float32: end-effector position (3), orientation quaternion xyzw (4), measured closedness (1)."""
        pos, orn = self.ee_pose()
        return np.array([*pos, *orn, 1.0 - self.finger_width() / (2 * FINGER_MAX)], dtype=np.float32)

    # --- control -----------------------------------------------------------------------------------------
    def _rest_for(self, quat) -> list[float]:
        forward = float(matrix_from_quat(quat)[0, 2])  # approach axis · world x
        w = float(np.clip((forward - 0.4) / 0.4, 0.0, 1.0))
        rest = (1 - w) * np.asarray(REST_POSE) + w * np.asarray(REST_FRONT)
        return list(rest) + [FINGER_MAX, FINGER_MAX]

    def _ik(self, pos, quat) -> list[float]:
        q = p.calculateInverseKinematics(
            self.body, EE_LINK, pos, quat, lowerLimits=self.lower, upperLimits=self.upper,
            jointRanges=self.ranges, restPoses=self._rest_for(quat), maxNumIterations=50, residualThreshold=1e-4,
            physicsClientId=self.client)
        return list(q[:7])

    def _apply_joint_targets(self, q) -> None:
        p.setJointMotorControlArray(self.body, ARM_JOINTS, p.POSITION_CONTROL, targetPositions=q,
                                    forces=[240.0] * 7, positionGains=[0.08] * 7, physicsClientId=self.client)

    def _apply_gripper(self) -> None:
        width = FINGER_MAX * (1.0 - self.closedness)
        p.setJointMotorControlArray(self.body, FINGER_JOINTS, p.POSITION_CONTROL, targetPositions=[width] * 2,
                                    forces=[40.0] * 2, physicsClientId=self.client)

    def command(self, delta_pos, delta_rotvec, closedness: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Move the commanded target by the deltas (world frame). Returns (old pos, old quat, new pos, new quat)."""
        old_pos, old_quat = self.target_pos.copy(), self.target_quat.copy()
        new_pos = self.target_pos + np.asarray(delta_pos, dtype=np.float64)
        for i, (lo, hi) in enumerate(WORKSPACE):
            new_pos[i] = np.clip(new_pos[i], lo, hi)
        new_quat = quat_mul(quat_from_rotvec(delta_rotvec), self.target_quat)
        new_quat /= np.linalg.norm(new_quat)
        self.target_pos, self.target_quat = new_pos, new_quat
        self.closedness = float(np.clip(closedness, 0.0, 1.0))
        self._apply_gripper()
        return old_pos, old_quat, new_pos, new_quat

    def track(self, pos, quat) -> None:
        """Point the joint motors at an intermediate target (one IK solve)."""
        self._apply_joint_targets(self._ik(pos, quat))

    def update_grasp(self) -> None:
        """Weld an object held between both closing fingers; let go when the gripper opens."""
        c = self.client
        if self._held is not None and self.closedness < 0.5:
            p.removeConstraint(self._constraint, physicsClientId=c)
            self._held, self._constraint = None, None
        # something must be between the fingers: fully shut fingers pressing on a thing (pushing a drawer
        # with the closed gripper) do not grasp it
        if self._held is None and self.closedness >= 0.5 and self.finger_width() > 0.005:
            for body, link in self.candidates:
                touching = all(
                    p.getContactPoints(self.body, body, linkIndexA=f, linkIndexB=link, physicsClientId=c)
                    for f in FINGER_JOINTS)
                if touching:
                    self._weld(body, link)
                    break

    def _weld(self, body: int, link: int) -> None:
        c = self.client
        # constraint frames are relative to each link's centre of mass, so work in those frames throughout
        hs = p.getLinkState(self.body, HAND_LINK, computeForwardKinematics=True, physicsClientId=c)
        if link == -1:
            opos, oorn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        else:
            ls = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=c)
            opos, oorn = ls[0], ls[1]
        inv_pos, inv_orn = p.invertTransform(hs[0], hs[1])
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, opos, oorn)
        self._constraint = p.createConstraint(
            self.body, HAND_LINK, body, link, p.JOINT_FIXED, (0, 0, 0),
            parentFramePosition=rel_pos, childFramePosition=(0, 0, 0),
            parentFrameOrientation=rel_orn, childFrameOrientation=(0, 0, 0, 1), physicsClientId=c)
        p.changeConstraint(self._constraint, maxForce=300.0, physicsClientId=c)
        self._held = (body, link)

    def touching(self, body: int, link: int | None = None) -> bool:
        """Whether any part of the robot touches ``body`` (optionally one of its links)."""
        kw = {} if link is None else {"linkIndexB": link}
        return bool(p.getContactPoints(self.body, body, physicsClientId=self.client, **kw))
