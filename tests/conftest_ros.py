"""ROS integration-test harness: fixtures, imported by tests/conftest.py (`from conftest_ros import *`).

Every ROS participant a test makes, in-process or as a subprocess, runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the session's own ROS_DOMAIN_ID (derived from the
pytest process id), whatever PICO_ROS_FLEET says: test traffic never leaves loopback and never
meets another run's. Subprocesses are stopped by pid at teardown, failures included
(SIGINT, then SIGTERM, then SIGKILL), and once more at interpreter exit as a last resort; their
output goes to a log file whose tail is printed at teardown (pytest shows it when a test fails).

Fixtures:
  ros_domain     session domain id (1..101)
  ros_environ    environment dict for child ROS processes
  ros_context    an initialised in-process rclpy Context (shut down afterwards)
  ros_context_module  the same, one per test module (for a scenario shared by several tests)
  ros_probe      a RosProbe node in that context: subscribe, publish, spin_until, graph queries
  ros_launch     factory: ros_launch(argv, name) -> RosProcess, a started child process
"""
from __future__ import annotations

import atexit
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pico_ros.env import child_env, domain_for_pid

__all__ = ["RosProbe", "RosProcess", "ros_domain", "ros_environ", "ros_context", "ros_context_module",
           "ros_probe", "ros_launch", "python_node_argv", "local_env"]

_LIVE: dict[int, subprocess.Popen] = {}


def local_env(domain: int, base: dict | None = None) -> dict[str, str]:
    """`base` (default: this process's environment) for a child ROS process in `domain`, on loopback."""
    env = dict(os.environ if base is None else base)
    env.pop("PICO_ROS_FLEET", None)
    env = child_env(domain, env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == str(domain)
    return env


def python_node_argv(module: str, *ros_args: str, params: dict | None = None) -> list[str]:
    """`python -m module --ros-args -p k:=v ...` for a node module with a main()."""
    argv = [sys.executable, "-m", module]
    extra = [a for k, v in (params or {}).items() for a in ("-p", f"{k}:={_ros_value(v)}")]
    if extra or ros_args:
        argv += ["--ros-args", *extra, *ros_args]
    return argv


def _ros_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f"'{v}'" if v == "" else v
    return repr(v)


class RosProcess:
    """A child ROS process with its log; stop() ends it by pid."""

    def __init__(self, argv: list[str], name: str, env: dict, log_dir: Path):
        self.name, self.argv = name, argv
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(argv, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        _LIVE[self.proc.pid] = self.proc

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self):
        return self.proc.poll()

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, grace_s: float = 5.0) -> int | None:
        """SIGINT (the node's clean shutdown), then SIGTERM, then SIGKILL; returns the exit code."""
        rc = _stop(self.proc, grace_s)
        self._log.close()
        return rc


def _stop(proc: subprocess.Popen, grace_s: float) -> int | None:
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        if proc.poll() is not None:
            break
        try:
            os.kill(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            continue
    _LIVE.pop(proc.pid, None)
    return proc.poll()


@atexit.register
def _stop_leftovers():
    for proc in list(_LIVE.values()):
        _stop(proc, 1.0)


class RosProbe:
    """An in-process node for tests: collect messages, publish, spin until a condition holds."""

    def __init__(self, context, name: str = "pico_test_probe"):
        from rclpy.experimental.events_executor import EventsExecutor
        from rclpy.node import Node

        self.node = Node(name, context=context)
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        self.received: dict[str, list] = {}

    def subscribe(self, topic: str, msg_type, qos) -> list:
        """Messages on `topic` are appended to the returned list as they arrive (while spinning)."""
        box = self.received.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, box.append, qos)
        return box

    def publisher(self, topic: str, msg_type, qos):
        return self.node.create_publisher(msg_type, topic, qos)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def spin_until(self, condition, timeout: float = 10.0) -> bool:
        """Spin until condition() is true (checked after every callback); False on timeout."""
        end = time.monotonic() + timeout
        while not condition():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def topic_types(self) -> dict[str, list[str]]:
        """What `ros2 topic list -t` would print, as {name: [type, ...]}."""
        return dict(self.node.get_topic_names_and_types())

    def destroy(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture(scope="session")
def ros_domain() -> int:
    return domain_for_pid(os.getpid())


@pytest.fixture(scope="session")
def ros_environ(ros_domain) -> dict[str, str]:
    return local_env(ros_domain)


@contextlib.contextmanager
def _context(domain: int):
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    # rcl reads the discovery range from this process's environment when the context starts.
    from pico_ros.env import DROPPED_LOCAL

    saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID",
                                            "ROS_STATIC_PEERS", *DROPPED_LOCAL)}
    os.environ.update({k: v for k, v in local_env(domain).items() if k in saved})
    for k in DROPPED_LOCAL:
        os.environ.pop(k, None)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def ros_context(ros_domain):
    with _context(ros_domain) as ctx:
        yield ctx


@pytest.fixture(scope="module")
def ros_context_module(ros_domain):
    with _context(ros_domain) as ctx:
        yield ctx


@pytest.fixture
def ros_probe(ros_context):
    probe = RosProbe(ros_context)
    try:
        yield probe
    finally:
        probe.destroy()


@pytest.fixture
def ros_launch(ros_environ, tmp_path):
    """ros_launch(argv, name, env=None) starts a child; every child is stopped at teardown."""
    started: list[RosProcess] = []

    def launch(argv: list[str], name: str, env: dict | None = None) -> RosProcess:
        p = RosProcess(argv, name, ros_environ if env is None else local_env(int(ros_environ["ROS_DOMAIN_ID"]), env),
                       tmp_path)
        started.append(p)
        return p

    try:
        yield launch
    finally:
        for p in reversed(started):
            rc = p.stop()
            tail = "\n".join(p.log().splitlines()[-30:])
            print(f"--- {p.name} (pid {p.pid}, exit {rc}) log tail ---\n{tail}")
