"""Fuzz test (issue 14): a rogue rclpy node (pico_ros.rogue) sends thousands of malformed,
out-of-range, stale, future, duplicated, replayed and spoofed messages on every topic the sim and
the agents subscribe to during a real `pico run` (sim + two agent processes, fleet key on). The
run must follow the clean run's trajectory step for step (the batched policy's: the ROS run equals
it, tests/test_ros_equivalence.py), no process may die, and every message must be counted exactly
(pico_ros.fuzz.check_counts)."""
from __future__ import annotations

import numpy as np
import pytest

from conftest_ros import ros_context, ros_domain, ros_environ, ros_launch  # noqa: F401
from sim.evaluate import EvalConfig, run_batch
from sim.movingai import load_instance
from sim.paths import benchmarks_dir
from sim.planners import make_planner

CELL = "20x20/8agents_density0.2"


def test_a_rogue_changes_nothing_and_every_message_is_counted(tmp_path, ros_context, ros_launch):
    from test_ros_equivalence import batched_paths

    from pico_ros.commands.run import default_model
    from pico_ros.fuzz import check_counts, fuzz_run

    m = benchmarks_dir() / CELL / "id00.map"
    if not m.exists():
        pytest.skip(f"benchmark instance {m} not available")
    inst = load_instance(m, m.with_suffix(".scen"))
    model = default_model()
    out = fuzz_run(lambda argv: ros_launch(argv, "pico_run"), ros_context, m, model, tmp_path / "logs",
                   inst.n_agents, procs=2, episodes=2, max_steps=40, budget=2500)
    assert out["rc"] == 0, out  # every process lived, every episode completed (pico run says so otherwise)
    res, rogue = out["results"], out["rogue"]
    assert rogue["total"] >= 1000, rogue  # thousands of messages... at least one
    # every kind of attack went out
    kinds = {k.split("/")[0] for k in rogue["kinds"]}
    assert {"garbage", "truncated", "replay", "copy", "stale", "future", "range", "nonfinite", "unknown",
            "spoof", "map_size", "map_value", "map_frame", "map_stale", "map_future", "map_garbage",
            "goal_offcentre", "goal_offmap", "goal_nan", "goal_frame", "goal_future", "goal_garbage"} <= kinds, kinds
    # the outcome is the clean run's, step for step
    want_paths, want_rec, _, _ = batched_paths(model, inst, mask=False)
    ev = run_batch(make_planner("pico", {"model": model}), [inst], EvalConfig(max_steps=40), np.random.default_rng(0))[0]
    steps = min(41, len(want_paths[0]))
    for rec in res["cells"][0]["records"]:
        assert rec["complete"] and rec["ros"]["missing_commands"] == 0
        assert rec["paths"] == [p[:steps] for p in want_paths]
        assert {k: rec[k] for k in ("SR", "CA", "MS", "CO")} == {k: ev[k] for k in ("SR", "CA", "MS", "CO")}
    # every message counted: accepted = sent, dropped = the rogue's, by reason
    assert check_counts(res, rogue) == []
    assert res["ros"]["agent_fallbacks"] == {}
