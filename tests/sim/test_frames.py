"""A hand frame and a robot frame of the same scene differ where the hand/arm is, and only there."""

import numpy as np

from v2r.sim.env import Env


def test_hand_and_robot_frames_differ_where_the_actor_is():
    task, seed, size = "pick coke can", 4, 64
    with Env(task, seed, size, embodiment="robot") as r, Env(task, seed, size, embodiment="human") as h, \
            Env(task, seed, size, embodiment="human") as empty:
        empty.agent.move_to((-3.0, 0.0, 3.0), empty.agent.quat, 0.0)  # the hand far out of view: scene only
        robot, hand, scene = (e.observe().astype(int) for e in (r, h, empty))
    arm = np.abs(robot - scene).sum(-1) > 0
    person = np.abs(hand - scene).sum(-1) > 0
    assert arm.mean() > 0.03 and person.mean() > 0.01  # both actors are in view
    differ = np.abs(robot - hand).sum(-1) > 0
    assert differ.mean() > 0.03
    assert not (differ & ~(arm | person)).any()  # same scene everywhere else
    # the robot's pixels are its white/grey arm; the person's are skin and sleeve colours
    assert not np.array_equal(robot[arm & ~person].mean(0).round(), hand[person & ~arm].mean(0).round())


def test_scene_classes_label_the_pixels_of_what_is_there():
    from v2r.sim.env import SCENE_CLASSES

    task, seed, size = "pick coke can", 4, 64
    with Env(task, seed, size, embodiment="robot") as r, Env(task, seed, size, embodiment="human") as h:
        rgb, robot = r.observe_classes()
        assert np.array_equal(rgb, r.observe())  # the same image as without classes
        names = {SCENE_CLASSES[i] for i in np.unique(robot)}
        assert {"counter", "cabinet", "middle drawer", "drawer handle", "robot arm", "coke can"} <= names
        assert "human hand" not in names
        _, hand = h.observe_classes()
        assert "human hand" in {SCENE_CLASSES[i] for i in np.unique(hand)}
        assert "robot arm" not in {SCENE_CLASSES[i] for i in np.unique(hand)}
        # lift the can out of view: its pixels go, and what was behind it is labelled instead
        can = SCENE_CLASSES.index("coke can")
        was = robot == can
        import pybullet as p

        p.resetBasePositionAndOrientation(r.world.objects["coke can"], (0, 0, -3), (0, 0, 0, 1), physicsClientId=r.world.client)
        _, moved = r.observe_classes()
        assert not (moved == can).any() and (moved[was] != can).all()
