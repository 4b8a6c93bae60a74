"""The model: network, CBRP, policy, training, export (torch, no rclpy).

Importing any part of it sets OMP_WAIT_POLICY=PASSIVE (unless set already), which OpenMP reads
when torch loads: its spinning worker threads make torch several times slower on a busy 2-core
machine (measured 345 against 1681 agent-steps/s of training with 2 threads under load 6, and 66
against 20 CPU s of a 450-agent asynchronous run beside another job). So every process that gets
torch through this package gets the setting: the CLI, the ROS agent hosts, scripts, the tests.
"""
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
