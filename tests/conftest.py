"""Test-wide set-up. The whole pytest process and its children keep ROS discovery on this host,
in a domain of their own (pico_ros.env), before anything can import rclpy."""
import os

import models  # noqa: F401,E402  (before any test module loads torch: OMP_WAIT_POLICY, models/__init__.py)
from pico_ros.env import DROPPED_LOCAL, domain_for_pid

os.environ.pop("PICO_ROS_FLEET", None)
for _k in DROPPED_LOCAL:
    os.environ.pop(_k, None)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(domain_for_pid()))

from conftest_ros import *  # noqa: E402,F401,F403  (ROS fixtures: ros_launch, ros_probe, ...)
