"""Execution without a global tick over ROS, real processes: 4 `pico-fake-agv` bridges on their own
clocks (jitter, stalls), one `pico-async-agents` process with the shipped model and 5 % report
loss, and the monitor; no sim node. The episode completes with every AGV on its goal, 0 vertex
conflicts, 0 swaps, and no two AGVs' occupancy intervals overlap on a cell."""
import json
import time

from pico_msgs_py import auth
from pico_ros.fleet_run import FleetJob, agents_argv, fake_agv_argv, monitor_argv
from sim.movingai import load_instance
from sim.occupancy import overlaps
from sim.paths import benchmarks_dir
from sim.settings import AsyncSettings


def test_a_fleet_of_fake_agvs_and_async_agents_finishes_without_conflicts(tmp_path, ros_launch, ros_environ, ros_probe):
    m = benchmarks_dir() / "20x20/4agents_density0.1/id00.map"
    inst = load_instance(m, m.with_suffix(".scen"))
    world = AsyncSettings(move_s=0.5, jitter=0.2, stall_prob=0.1, stall_max=2, beat_s=0.2, patience_s=0.5)
    job = FleetJob(m, m.with_suffix(".scen"), 4, [[0, 1, 2, 3]], "", tmp_path, world=world, loss=0.05, max_steps=200,
                   start_timeout=60.0, pose_rate_hz=5.0)
    env = dict(ros_environ, PICO_FLEET_KEY_FILE=str(auth.new_key_file(tmp_path / "fleet.key")))
    mon = ros_launch(monitor_argv(job), "monitor", env)
    for i in range(4):
        ros_launch(fake_agv_argv(job, i), f"agv{i}", env)
    ros_launch(agents_argv(job, 0, [0, 1, 2, 3]), "agents", env)

    def nodes():
        return {name for name, _ in ros_probe.node.get_node_names_and_namespaces()}

    assert ros_probe.spin_until(lambda: {"pico_monitor", "pico_fake_agv"} <= nodes()
                                and any(n.startswith("pico_async_agents_") for n in nodes()), timeout=60), nodes()
    assert "pico_sim" not in nodes()  # nobody steps the fleet
    end = time.monotonic() + 150
    while mon.poll() is None and time.monotonic() < end:
        ros_probe.spin(0.2)
    assert mon.poll() == 0, mon.log()
    out = json.loads((tmp_path / "monitor.json").read_text())
    rec = out["episodes"][0]
    assert rec["complete"] and rec["SR"] == 100.0, rec
    assert (rec["VC"], rec["SW"]) == (0, 0)
    occ = rec["occupancy"]
    assert len(occ) == 4 and overlaps(occ) == []
    for i, held in enumerate(occ):  # each AGV from its start to its goal, in cells next to each other
        assert held[0][:2] == [int(inst.starts[i, 1]), int(inst.starts[i, 0])]
        assert held[-1][:2] == [int(inst.goals[i, 1]), int(inst.goals[i, 0])]
        assert all(abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 for a, b in zip(held, held[1:]))
    assert rec["moves"] == sum(len(h) - 1 for h in occ) and rec["TM"] >= rec["moves"]
    assert out["topics"]["received"]["/pico/reports"]["accepted"] > 0


def test_pico_async_agents_refuses_push_with_one_line(tmp_path, ros_launch):
    """Push (PIBT over one tick's moves) needs a global tick: the process says so and exits 2."""
    m = benchmarks_dir() / "20x20/4agents_density0.1/id00.map"
    job = FleetJob(m, m.with_suffix(".scen"), 4, [[0, 1]], "", tmp_path, overrides={"push": True, "coordinate": True},
                   world=AsyncSettings())
    run = ros_launch(agents_argv(job, 0, [0, 1]), "agents")
    assert run.wait(60) == 2, run.log()
    err = [line for line in run.log().splitlines() if line.startswith("pico-async-agents:")]
    assert len(err) == 1 and "push" in err[0] and "global tick" in err[0], run.log()


def test_pico_run_async_lifelong_hands_out_errands_on_arrival(tmp_path, ros_launch):
    """`pico run --async --lifelong` on a LoRR instance: 8 fake AGVs, the agents, the monitor's task
    board publishing each next errand, with a cap of 5 at work, trades and handovers; errands get
    done, the table of `pico eval --lifelong`, no conflict, no overlapping intervals, and the
    agents took goals after their first."""
    import sys

    from sim.paths import shared_dir

    lorr = shared_dir() / "benchmarks/lorr2024/warehouse.domain/warehouse_small_r2_100.json"
    out = tmp_path / "run.json"
    run = ros_launch([sys.executable, "-m", "pico_ros.cli", "run", "--async", "--lifelong", "--lorr", str(lorr),
                      "--agents", "8", "--steps", "25", "--agvs-per-proc", "8", "--json", str(out),
                      "--logs", str(tmp_path / "logs"), "--timeout", "150",
                      "--max-working", "0.004", "--swap-tasks", "--redispatch"], "pico_run")
    assert run.wait(180) == 0, run.log()
    assert "tasks" in run.log() and "thru/step" in run.log()
    res = json.loads(out.read_text())
    (cell,) = res["cells"]
    assert res["lifelong"] and cell["agents"] == 8 and cell["steps"] == 25 and cell["errands_finished"] > 0
    assert (cell["max_working"], cell["swap_tasks"], cell["redispatch"]) == (0.004, True, True)
    mon = json.loads((tmp_path / "logs" / "monitor.json").read_text())
    assert (mon["config"]["swap_tasks"], mon["config"]["redispatch"]) == (True, True)  # the monitor ran them
    assert "task_handovers" in mon["episodes"][0]
    rec = cell["records"][0]
    assert (rec["VC"], rec["SW"]) == (0, 0) and overlaps(rec["occupancy"]) == [] and rec["complete"]
    stats = [json.loads(p.read_text()) for p in sorted((tmp_path / "logs").glob("agents*.json"))]
    agents = [a for s in stats for a in s["agents"].values()]
    assert len(agents) == 8 and sum(a["goal_number"] for a in agents) > 0  # goals after the first came
    assert all(a.get("goal_old", 0) == 0 for a in agents)
    assert res["async"]["counts"]["moves"] > 0
    bad = ros_launch([sys.executable, "-m", "pico_ros.cli", "run", "--async", "--agents", "6", "--swap-tasks"], "bad")
    assert bad.wait(60) != 0 and "--swap-tasks and --redispatch without --lifelong" in bad.log()
