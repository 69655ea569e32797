#!/usr/bin/env python3
"""Tests of examples/ros_node.py's message mapping, without a ROS install: a driver's
PointCloud2 forwarded byte for byte, joint states and the camera pose into RobotState, and a
planned Trajectory into Baxter's FollowJointTrajectory and gripper goals (joint names,
time_from_start split into secs and nsecs, the 0-100 gripper position, refusals).

    python3 -m venv .venv && .venv/bin/pip install grpcio grpcio-tools
    .venv/bin/python examples/test_ros_node.py
"""
import os
import sys
import types
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ros_node  # noqa: E402

PB, _ = ros_node.load_stubs()
JOINTS = [f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]


def trajectory(times_s, arm="left", gripper=40.0):
    t = PB.Trajectory(arm=arm, joint_names=JOINTS, chosen=True, duration_s=times_s[-1],
                      gripper=PB.GripperCommand(arm=arm, opening_m=0.016,
                                                position_percent=gripper))
    for k, s in enumerate(times_s):
        p = t.points.add()
        p.positions.extend([0.1 * k + j for j in range(7)])
        p.velocities.extend([0.0] * 7)
        p.accelerations.extend([0.0] * 7)
        p.time_from_start.seconds = int(s)
        p.time_from_start.nanos = round((s - int(s)) * 1e9)
    return t


class Mapping(unittest.TestCase):
    def test_a_driver_cloud_is_forwarded_field_for_field(self):
        f = types.SimpleNamespace
        msg = f(height=480, width=640, is_bigendian=0, point_step=32, row_step=32 * 640,
                is_dense=False, data=bytes(range(256)) * 4,
                fields=[f(name=n, offset=o, datatype=7, count=1)
                        for n, o in (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))])
        c = ros_node.cloud_to_proto(msg, PB)
        self.assertEqual((c.height, c.width, c.point_step, c.row_step), (480, 640, 32, 20480))
        self.assertEqual([(x.name, x.offset, x.datatype) for x in c.fields],
                         [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 7)])
        self.assertEqual(c.data, msg.data)
        self.assertFalse(c.is_bigendian)

    def test_joint_states_and_the_camera_pose_become_the_robot_state(self):
        js = types.SimpleNamespace(name=JOINTS, position=[0.5] * 7)
        s = ros_node.robot_state(js, (0.043, 0, 0.557, -0.65, 0.65, -0.27, 0.27), PB)
        self.assertEqual(list(s.joint_names), JOINTS)
        self.assertEqual(list(s.positions), [0.5] * 7)
        self.assertAlmostEqual(s.base_from_camera.qw, 0.27)

    def test_the_chosen_trajectory_becomes_the_arm_and_gripper_goals(self):
        g = ros_node.trajectory_goal(trajectory([0.0, 0.25, 1.5, 2.000000001]))
        self.assertEqual(g["arm_action"], "/robot/limb/left/follow_joint_trajectory")
        self.assertEqual(g["gripper_action"], "/robot/end_effector/left_gripper/gripper_action")
        self.assertEqual(g["joint_names"], JOINTS)
        self.assertEqual([p["time_from_start"] for p in g["points"]],
                         [(0, 0), (0, 250_000_000), (1, 500_000_000), (2, 1)])
        self.assertAlmostEqual(g["points"][2]["positions"][3], 3.2)
        self.assertEqual(g["gripper_position"], 40.0)
        right = ros_node.trajectory_goal(trajectory([0.0, 1.0], arm="right"))
        self.assertEqual(right["arm_action"], "/robot/limb/right/follow_joint_trajectory")

    def test_a_trajectory_the_robot_cannot_take_is_refused(self):
        with self.assertRaisesRegex(ValueError, "does not increase"):
            ros_node.trajectory_goal(trajectory([0.0, 1.0, 1.0]))
        with self.assertRaisesRegex(ValueError, "outside 0-100"):
            ros_node.trajectory_goal(trajectory([0.0, 1.0], gripper=140.0))
        with self.assertRaisesRegex(ValueError, "arm"):
            ros_node.trajectory_goal(trajectory([0.0, 1.0], arm="head"))
        bad = trajectory([0.0, 1.0])
        del bad.points[1].positions[6]
        with self.assertRaisesRegex(ValueError, "6 positions for 7 joints"):
            ros_node.trajectory_goal(bad)

    def test_the_stream_yields_the_chosen_trajectory_and_the_summary(self):
        other = trajectory([0.0, 1.0], arm="right")
        other.chosen = False
        events = [PB.PlanEvent(trajectory=other), PB.PlanEvent(trajectory=trajectory([0, 1])),
                  PB.PlanEvent(summary=PB.Summary(chosen_arm="left"))]
        t, s = ros_node.chosen_trajectory(events)
        self.assertEqual((t.arm, s.chosen_arm), ("left", "left"))


if __name__ == "__main__":
    unittest.main()
