"""A real `pico-fake-agv` process checked by a real `pico bridge-check` process: it conforms (PASS,
exit 0) with the map from /map and sealed messages; with a deliberate defect the check fails (exit
1) naming the clause."""
import sys

import pytest

from conftest_ros import python_node_argv

MAP = "type octile\nheight 4\nwidth 5\nmap\n.....\n.@...\n.....\n...@.\n"


def _check(ros_launch, ros_probe, argv, env=None):
    p = ros_launch([sys.executable, "-m", "pico_ros.cli", "bridge-check", *argv], "check", env)
    assert ros_probe.spin_until(lambda: p.poll() is not None, timeout=120), "bridge-check did not finish"
    return p.poll(), p.log()


def test_fake_agv_passes_the_bridge_check(tmp_path, ros_probe, ros_launch, ros_environ):
    from pico_msgs_py import GridMap, auth
    from pico_msgs_py import topics as t
    from nav_msgs.msg import OccupancyGrid
    from sim.movingai import parse_map

    (tmp_path / "t.map").write_text(MAP)
    pub = ros_probe.publisher(t.MAP, OccupancyGrid, t.LATCHED_QOS)  # the map from /map, as a map server gives it
    pub.publish(GridMap(parse_map(MAP), 0.5).to_msg())
    env = dict(ros_environ, PICO_FLEET_KEY_FILE=str(auth.new_key_file(tmp_path / "fleet.key")))
    scen = tmp_path / "t.scen"  # its start cell: agent 2's, (row 2, col 1)
    scen.write_text("version 1\n" + "".join(f"0\tt.map\t5\t4\t{x}\t{y}\t0\t0\t4\n" for x, y in ((0, 0), (4, 0), (1, 2))))
    ros_launch(python_node_argv("pico_ros.fake_agv_node", params={
        "id": 2, "scen": str(scen), "move_s": 0.4, "jitter_s": 0.1, "stall_prob": 0.5, "stall_max_s": 0.4,
        "seed": 1}), "fake_agv", env)
    rc, log = _check(ros_launch, ros_probe, ["--id", "2", "--timeout", "10"], env)
    assert rc == 0 and "bridge-check agent 2: PASS" in log, log
    assert log.count("PASS ") == 14  # every clause


@pytest.mark.parametrize("defect,clause", [("off_centre", "pose.idle_centre"), ("frame", "pose.frame")])
def test_a_broken_bridge_fails_the_check_with_the_clause_named(tmp_path, ros_probe, ros_launch, defect, clause):
    (tmp_path / "t.map").write_text(MAP)
    ros_launch([sys.executable, "-m", "pico_ros.cli", "fake-agv", "--id", "1", "--row", "0", "--col", "0",  # `pico fake-agv`
                "--move-s", "0.3", "--map", str(tmp_path / "t.map"), "--defect", defect], "fake_agv")
    rc, log = _check(ros_launch, ros_probe, ["--id", "1", "--map", str(tmp_path / "t.map"), "--timeout", "5"])
    assert rc == 1 and f"FAIL {clause}:" in log and "bridge-check agent 1: FAIL" in log, log
    if defect == "off_centre":  # the rest of the contract holds: only the poses fail
        assert "PASS cmd.transitions" in log and "PASS cmd.refusal" in log and "PASS rate.exec" in log, log


def test_bridge_check_without_a_bridge_fails_discovery(ros_probe, ros_launch, tmp_path):
    (tmp_path / "t.map").write_text(MAP)
    rc, log = _check(ros_launch, ros_probe, ["--id", "9", "--map", str(tmp_path / "t.map"), "--timeout", "1"])
    assert rc == 1 and "FAIL discovery:" in log and "FAIL cmd.transitions" in log, log
