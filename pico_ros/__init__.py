"""PICO's ROS 2 side: the sim node, the agent nodes and hosts, `pico run` and the benchmarks.

Importing the package applies the local discovery defaults of pico_ros.env to this process's
environment (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a domain of its own, the Fast DDS overrides
dropped; nothing with PICO_ROS_FLEET=1). Project code starts rclpy through init_ros() anyway; this
also covers a tool or a user's script that uses PICO's ROS code and initialises rclpy itself.
"""
from .env import RosEnvError as _RosEnvError
from .env import apply_ros_env as _apply_ros_env

try:
    _apply_ros_env()
except _RosEnvError:  # a bad ROS_DOMAIN_ID: rclpy.init fails on it; commands report it themselves
    pass
