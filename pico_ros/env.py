"""ROS process environment defaults: keep DDS discovery on this host, in a domain of our own.

Fast DDS multicasts discovery onto the network by default (FACTS section 6). Every PICO process
initialises rclpy through `init_ros()` (apply_ros_env, then rclpy.init; a test checks that nothing
else in the project calls rclpy.init) so that, unless the user opts into a real
multi-host fleet with `PICO_ROS_FLEET=1`, traffic stays on loopback
(`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`) and in a domain no other run on this machine uses.

The project's virtual environment applies the same defaults to *every* Python process it starts,
whether or not it imports PICO (a plain rclpy script, a tool): `make` writes SITE_HOOK into its
site-packages (install_site_hook), a .pth line whose module imports pico_ros, whose import applies
them (and, should that import fail, applies them from this file). PICO_ROS_FLEET=1 switches all of it off.

The domain: an explicit `domain_id`, else `ROS_DOMAIN_ID` already in the environment (so a parent
such as `pico run` or the test harness puts its children in one domain), else one derived from
the process id. To join nodes started from separate shells, export the same `ROS_DOMAIN_ID`.
"""
from __future__ import annotations

import os

FLEET_VAR = "PICO_ROS_FLEET"
# Fast DDS on Linux maps domains 0..101 to ports without clashes; 0 is the ROS default that
# other ROS users on the host are likely to be in, so we stay in 1..101.
DOMAIN_MIN, DOMAIN_MAX = 1, 101


# Dropped from a local (non-fleet) process's environment: ROS_LOCALHOST_ONLY is deprecated in Jazzy
# and, if set to 1, overrides the range; a Fast DDS XML profile file replaces the participant
# settings the range is applied to (a session's experiment with one sent a multicast packet at
# the network), so a local run uses none.
# Also the Fast DDS variables that replace its transports or discovery (a discovery server is
# contacted off-host whatever the range says; an environment file can set any of these).
DROPPED_LOCAL = ("ROS_LOCALHOST_ONLY", "FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE",
                 "ROS_DISCOVERY_SERVER", "FASTDDS_BUILTIN_TRANSPORTS", "FASTDDS_ENVIRONMENT_FILE")


class RosEnvError(ValueError):
    """A ROS_DOMAIN_ID that is not an integer in range."""


def fleet_mode(environ: dict | None = None) -> bool:
    env = os.environ if environ is None else environ
    return env.get(FLEET_VAR, "").strip().lower() in ("1", "true", "yes", "on")


def domain_for_pid(pid: int | None = None) -> int:
    """A domain id in DOMAIN_MIN..DOMAIN_MAX derived from a process id (default: ours)."""
    pid = os.getpid() if pid is None else int(pid)
    return DOMAIN_MIN + pid % (DOMAIN_MAX - DOMAIN_MIN + 1)


def check_domain(domain_id) -> int:
    try:
        d = int(str(domain_id).strip())
    except ValueError:
        raise RosEnvError(f"ROS_DOMAIN_ID must be an integer, got {domain_id!r}") from None
    if not 0 <= d <= 232:
        raise RosEnvError(f"ROS_DOMAIN_ID must be in 0..232, got {d}")
    return d


def ros_env(domain_id: int | None = None, environ: dict | None = None) -> dict[str, str]:
    """The variables a PICO ROS process needs, to merge into its environment.

    In fleet mode (PICO_ROS_FLEET=1) nothing is imposed: the ROS defaults (or the user's own
    settings) stay, except an explicit `domain_id`.
    """
    env = os.environ if environ is None else environ
    if fleet_mode(env):
        return {} if domain_id is None else {"ROS_DOMAIN_ID": str(check_domain(domain_id))}
    if domain_id is None:
        current = env.get("ROS_DOMAIN_ID", "").strip()
        domain_id = check_domain(current) if current else domain_for_pid()
    return {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(check_domain(domain_id)),
        # Static peers would be contacted whatever the range says; a local run needs none.
        "ROS_STATIC_PEERS": "",
    }


def apply_ros_env(domain_id: int | None = None) -> dict[str, str]:
    """Set `ros_env(domain_id)` in os.environ (call before rclpy.init); returns what was set.
    Fails closed: a local process gets the loopback range even when its domain id is bad (the
    RosEnvError still comes), so no caller that reports the error later can start on the subnet."""
    if not fleet_mode():
        os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="")
        for k in DROPPED_LOCAL:
            os.environ.pop(k, None)
    values = ros_env(domain_id)
    os.environ.update(values)
    return values


def child_env(domain_id: int | None = None, base: dict | None = None) -> dict[str, str]:
    """A full environment for a child ROS process: `base` (default os.environ) plus ros_env."""
    env = dict(os.environ if base is None else base)
    env.update(ros_env(domain_id, env))
    if not fleet_mode(env):
        for k in DROPPED_LOCAL:
            env.pop(k, None)
    return env


def init_ros(args=None, context=None, domain_id: int | None = None, **kwargs):
    """The one way PICO code starts rclpy: apply_ros_env(domain_id), then rclpy.init(...)."""
    apply_ros_env(domain_id)
    import rclpy

    rclpy.init(args=args, context=context, **kwargs)


SITE_HOOK = "pico_ros_local.pth"  # processed at interpreter start-up, after the editable install's finder
HOOK_MODULE = "pico_ros_local_hook"  # what the .pth line imports, beside it

# The hook fails closed: if `import pico_ros` fails (a checkout mid-edit or mid-merge on PYTHONPATH,
# the editable install being replaced), it loads this file directly and applies the same defaults.
_HOOK_SOURCE = '''"""Written by pico_ros.env.install_site_hook: keep ROS discovery on this host in every process."""
try:
    import pico_ros  # its import applies pico_ros.env's local defaults
except Exception:
    import importlib.util as _util

    _spec = _util.spec_from_file_location("_pico_ros_env", {env_file!r})
    _env = _util.module_from_spec(_spec)
    _spec.loader.exec_module(_env)
    try:
        _env.apply_ros_env()
    except _env.RosEnvError:  # the range is set already; rclpy reports the bad domain itself
        pass
'''


def install_site_hook(site_dir: str | None = None) -> str:
    """Write SITE_HOOK (and HOOK_MODULE, which it imports) into `site_dir` (default: this
    interpreter's site-packages); returns the .pth's path."""
    import sysconfig
    from pathlib import Path

    site = Path(site_dir or sysconfig.get_paths()["purelib"])
    (site / f"{HOOK_MODULE}.py").write_text(_HOOK_SOURCE.format(env_file=str(Path(__file__).resolve())))
    path = site / SITE_HOOK
    path.write_text(f"# PICO-ROS: keep ROS discovery on this host in every process (pico_ros.env)\nimport {HOOK_MODULE}\n")
    return str(path)


PROFILE_ENV = "PICO_PROFILE_DIR"  # set: the process's loop runs under cProfile, stats written there at exit


def run_profiled(fn, name: str):
    """fn(), under cProfile when PICO_PROFILE_DIR is set (`pico bench ros --profile N` sets it for
    the children; set it by hand for `pico run`): the stats go to $PICO_PROFILE_DIR/<name>_<pid>.prof."""
    if not os.environ.get(PROFILE_ENV):
        return fn()
    import cProfile

    prof = cProfile.Profile()  # (wall clock: a CPU-time timer made the profile 3x slower still)
    try:
        return prof.runcall(fn)
    finally:
        out = os.path.join(os.environ[PROFILE_ENV], f"{name}_{os.getpid()}.prof")
        os.makedirs(os.path.dirname(out), exist_ok=True)
        prof.dump_stats(out)
