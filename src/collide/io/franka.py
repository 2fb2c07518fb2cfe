"""Auto-detected bindings for robots' own state messages: Franka (ROS 1 / ROS 2) and KUKA iiwa.

Franka's ``tau_ext_hat_filtered`` is tau_J minus the model's expected torque, i.e. at rest
+(tau_J - g(q)), while the survey's eq. 16 gives tau_ext = g(q) - tau_J: so it is bound with
its sign flipped (``-/topic.tau_ext_hat_filtered``) to become tau_ext_ref in survey convention.
The franka-tactile dataset confirms it: its tau_ext tracks +(tau_J - g(q)) during touches.
"""

from __future__ import annotations

from collide.io.source import TopicInfo

FRANKA_ROS1 = ("franka_msgs/FrankaState", "franka_msgs/msg/FrankaState")
FRANKA_ROS2 = ("franka_msgs/msg/FrankaRobotState",)
# iiwa_stack (ROS 1): iiwa_msgs/JointTorque {Header header, JointQuantity torque(a1..a7)},
# JointPosition {.. position}, JointVelocity {.. velocity}: the torque is the joint torque
# sensors' reading, i.e. tau_J.
IIWA = {
    "iiwa_msgs/JointTorque": ("tau_J", "torque"),
    "iiwa_msgs/msg/JointTorque": ("tau_J", "torque"),
    "iiwa_msgs/JointPosition": ("q", "position"),
    "iiwa_msgs/msg/JointPosition": ("q", "position"),
    "iiwa_msgs/JointVelocity": ("dq", "velocity"),
    "iiwa_msgs/msg/JointVelocity": ("dq", "velocity"),
}


def franka_bindings(topic: TopicInfo) -> dict[str, str]:
    """Signal -> message path for one Franka state topic, {} when it is not one."""
    t = topic.name
    if topic.type in FRANKA_ROS1:
        return {
            "q": f"{t}.q",
            "dq": f"{t}.dq",
            "theta": f"{t}.theta",
            "dtheta": f"{t}.dtheta",
            "tau_J": f"{t}.tau_J",
            "q_d": f"{t}.q_d",
            "dq_d": f"{t}.dq_d",
            "ddq_d": f"{t}.ddq_d",
            "tau_ext_ref": f"-{t}.tau_ext_hat_filtered",
            "collision_ref": f"{t}.joint_collision",
        }
    if topic.type in FRANKA_ROS2:
        return {
            "q": f"{t}.measured_joint_state.position",
            "dq": f"{t}.measured_joint_state.velocity",
            "tau_J": f"{t}.measured_joint_state.effort",
            "theta": f"{t}.measured_joint_motor_state.position",
            "dtheta": f"{t}.measured_joint_motor_state.velocity",
            "q_d": f"{t}.desired_joint_state.position",
            "dq_d": f"{t}.desired_joint_state.velocity",
            "ddq_d": f"{t}.ddq_d",
            "tau_ext_ref": f"-{t}.tau_ext_hat_filtered.effort",
            "collision_ref": f"{t}.collision_indicators.is_joint_collision",
        }
    return {}


def iiwa_bindings(topic: TopicInfo) -> dict[str, str]:
    """Signal -> message path for one iiwa_msgs topic, {} when it is not one."""
    hit = IIWA.get(topic.type)
    if hit is None:
        return {}
    signal, fld = hit
    return {signal: f"{topic.name}.{fld}"}
