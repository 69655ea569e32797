#!/usr/bin/env python3
"""A reference ROS 1 node for Baxter: subscribes to the depth camera's cloud and the robot's joint
states, calls holeplan's PlanInsertion over gRPC, and hands the chosen trajectory to Baxter's
joint trajectory action, with the gripper opened to the planned opening first.

    rosrun <your_pkg> ros_node.py _server:=localhost:50051 \
        _cloud:=/camera/depth_registered/points _camera_frame:=camera_rgb_optical_frame

Setup: a ROS 1 install with rospy, tf2_ros, actionlib, control_msgs (Baxter's SDK brings them),
and `pip install grpcio grpcio-tools`. The stubs are generated from
proto/holeplan/v1/holeplan.proto at start, as in examples/python_client.py.

The message mapping, spelled out (and tested without ROS by examples/test_ros_node.py):

sensor_msgs/PointCloud2 -> holeplan.v1.RosPointCloud2, field for field, the driver's bytes
    unchanged: height, width, fields[] (name, offset, datatype, count), is_bigendian,
    point_step, row_step, data, is_dense.
sensor_msgs/JointState -> holeplan.v1.RobotState: name[] -> joint_names, position[] ->
    positions; the camera's pose from tf2 (base <- msg.header.frame_id) -> base_from_camera.
holeplan.v1.Trajectory (the one with chosen = true) ->
    control_msgs/FollowJointTrajectoryGoal on /robot/limb/<arm>/follow_joint_trajectory:
    trajectory.joint_names = joint_names (left_s0 ... left_w2); each point's positions,
    velocities, accelerations as they are; time_from_start = the Duration's seconds and nanos
    (rospy.Duration(secs, nsecs)); goal_time_tolerance 0.1 s.
    Trajectory.gripper.position_percent (0 closed .. 100 open) ->
    control_msgs/GripperCommandGoal on /robot/end_effector/<arm>_gripper/gripper_action,
    command.position (Baxter's electric gripper takes the same 0-100 scale), max_effort 50;
    sent and waited for before the arm moves.
"""

import os
import sys


ARM_ACTION = "/robot/limb/{arm}/follow_joint_trajectory"
GRIPPER_ACTION = "/robot/end_effector/{arm}_gripper/gripper_action"


def load_stubs():
    """holeplan_pb2 and holeplan_pb2_grpc, generated from the repository's proto (as the
    reference client does)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from python_client import load_stubs as generate
    return generate()


def cloud_to_proto(msg, pb):
    """A sensor_msgs/PointCloud2 (anything with its attributes) as holeplan.v1.RosPointCloud2."""
    return pb.RosPointCloud2(
        height=msg.height, width=msg.width,
        fields=[pb.PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
                for f in msg.fields],
        is_bigendian=bool(msg.is_bigendian), point_step=msg.point_step, row_step=msg.row_step,
        data=bytes(msg.data), is_dense=bool(msg.is_dense))


def robot_state(joint_state, base_from_camera, pb):
    """sensor_msgs/JointState and the camera pose (x, y, z, qx, qy, qz, qw) as RobotState."""
    x, y, z, qx, qy, qz, qw = base_from_camera
    return pb.RobotState(
        joint_names=list(joint_state.name), positions=[float(p) for p in joint_state.position],
        base_from_camera=pb.Pose(x=x, y=y, z=z, qx=qx, qy=qy, qz=qz, qw=qw))


def chosen_trajectory(events):
    """The chosen Trajectory of a PlanInsertion stream, and its Summary."""
    chosen, summary = None, None
    for ev in events:
        kind = ev.WhichOneof("event")
        if kind == "trajectory" and ev.trajectory.chosen:
            chosen = ev.trajectory
        elif kind == "summary":
            summary = ev.summary
    return chosen, summary


def trajectory_goal(traj):
    """The action goals for a holeplan.v1.Trajectory, as plain data (see the module's mapping).

    Returns {"arm_action", "joint_names", "points": [{"positions", "velocities",
    "accelerations", "time_from_start": (secs, nsecs)}], "goal_time_tolerance_s",
    "gripper_action", "gripper_position", "gripper_max_effort"}.
    """
    if traj.arm not in ("left", "right"):
        raise ValueError(f"trajectory for arm {traj.arm!r}, Baxter has left and right")
    n = len(traj.joint_names)
    points = []
    last_ns = -1
    for k, p in enumerate(traj.points):
        if len(p.positions) != n:
            raise ValueError(f"point {k}: {len(p.positions)} positions for {n} joints")
        ns = p.time_from_start.seconds * 10**9 + p.time_from_start.nanos
        if ns <= last_ns:
            raise ValueError(f"point {k}: time_from_start does not increase")
        last_ns = ns
        points.append({
            "positions": list(p.positions), "velocities": list(p.velocities),
            "accelerations": list(p.accelerations),
            "time_from_start": (ns // 10**9, ns % 10**9)})
    pos = traj.gripper.position_percent
    if not 0.0 <= pos <= 100.0:
        raise ValueError(f"gripper position {pos} outside 0-100")
    return {
        "arm_action": ARM_ACTION.format(arm=traj.arm), "joint_names": list(traj.joint_names),
        "points": points, "goal_time_tolerance_s": 0.1,
        "gripper_action": GRIPPER_ACTION.format(arm=traj.arm), "gripper_position": pos,
        "gripper_max_effort": 50.0}


def ros_goals(goal):
    """The ROS messages of `trajectory_goal`'s data (needs a ROS install)."""
    import rospy
    from control_msgs.msg import FollowJointTrajectoryGoal, GripperCommandGoal
    from trajectory_msgs.msg import JointTrajectoryPoint
    arm = FollowJointTrajectoryGoal()
    arm.trajectory.joint_names = goal["joint_names"]
    for p in goal["points"]:
        q = JointTrajectoryPoint()
        q.positions, q.velocities, q.accelerations = (
            p["positions"], p["velocities"], p["accelerations"])
        q.time_from_start = rospy.Duration(*p["time_from_start"])
        arm.trajectory.points.append(q)
    arm.goal_time_tolerance = rospy.Duration.from_sec(goal["goal_time_tolerance_s"])
    grip = GripperCommandGoal()
    grip.command.position = goal["gripper_position"]
    grip.command.max_effort = goal["gripper_max_effort"]
    return arm, grip


def main():
    import actionlib
    import grpc
    import rospy
    import tf2_ros
    from control_msgs.msg import FollowJointTrajectoryAction, GripperCommandAction
    from sensor_msgs.msg import JointState, PointCloud2

    rospy.init_node("holeplan_insertion")
    server = rospy.get_param("~server", "localhost:50051")
    cloud_topic = rospy.get_param("~cloud", "/camera/depth_registered/points")
    base_frame = rospy.get_param("~base_frame", "base")
    pb, pb_grpc = load_stubs()
    stub = pb_grpc.InsertionPlannerStub(grpc.insecure_channel(server))
    tf_buffer = tf2_ros.Buffer()
    tf2_ros.TransformListener(tf_buffer)
    joints = rospy.wait_for_message("/robot/joint_states", JointState, timeout=10)
    cloud = rospy.wait_for_message(cloud_topic, PointCloud2, timeout=10)
    t = tf_buffer.lookup_transform(base_frame, cloud.header.frame_id, cloud.header.stamp,
                                   rospy.Duration(1.0)).transform
    pose = (t.translation.x, t.translation.y, t.translation.z,
            t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w)
    req = pb.PlanRequest(sensor=pb.SensorInput(ros_cloud=cloud_to_proto(cloud, pb)),
                         robot=robot_state(joints, pose, pb))
    traj, summary = chosen_trajectory(stub.PlanInsertion(req, timeout=30))
    if traj is None:
        rospy.logerr("no plan: %s", summary.attempts if summary else "no summary")
        return 1
    goal = trajectory_goal(traj)
    arm_goal, grip_goal = ros_goals(goal)
    grip = actionlib.SimpleActionClient(goal["gripper_action"], GripperCommandAction)
    arm = actionlib.SimpleActionClient(goal["arm_action"], FollowJointTrajectoryAction)
    for client in (grip, arm):
        if not client.wait_for_server(rospy.Duration(5.0)):
            rospy.logerr("action server %s not up", client.action_client.ns)
            return 1
    grip.send_goal_and_wait(grip_goal, rospy.Duration(5.0))
    arm.send_goal_and_wait(arm_goal, rospy.Duration(traj.duration_s + 5.0))
    rospy.loginfo("insertion done: %s", arm.get_result())
    return 0


if __name__ == "__main__":
    sys.exit(main())
