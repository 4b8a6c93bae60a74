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
from sim.movingai import load_instance
from sim.paths import benchmarks_dir

CELL = "20x20/8agents_density0.2"
MAX_STEPS = 40
# The rogue paces itself in seconds, so a fast, quiet machine runs the episodes in less time and
# hears fewer attacks: 5 episodes gave 724 messages on one (about 2000 on a busy 2-core machine);
# fuzz_run also puts a floor under the tick (pico_ros.fuzz.TICK_FLOOR_S).
EPISODES = 10


@pytest.mark.parametrize("push", [False, True], ids=["fleet", "push"])
def test_a_rogue_changes_nothing_and_every_message_is_counted(tmp_path, ros_context, ros_launch, push):
    from pico_ros.commands.run import default_model
    from pico_ros.fuzz import check_counts, clean_run, fuzz_run

    m = benchmarks_dir() / CELL / "id00.map"
    if not m.exists():
        pytest.skip(f"benchmark instance {m} not available")
    inst = load_instance(m, m.with_suffix(".scen"))
    model = default_model()
    out = fuzz_run(lambda argv: ros_launch(argv, "pico_run"), ros_context, m, model, tmp_path / "logs",
                   inst.n_agents, procs=2, episodes=EPISODES, max_steps=MAX_STEPS, budget=6000,
                   overrides={"push": True} if push else None)
    assert out["rc"] == 0, out  # every process lived, every episode completed (pico run says so otherwise)
    res, rogue = out["results"], out["rogue"]
    # every message counted: accepted = sent, dropped = the rogue's, by reason
    bad = check_counts(res, rogue)
    assert bad == [], "\n".join(bad)
    if push:  # the agents did exchange push claims, every one of them counted above
        from pico_ros.fuzz import _legit_sent
        assert _legit_sent(res["ros"]["topics"])["/pico/pushes"] >= inst.n_agents * MAX_STEPS
    assert rogue["total"] >= 1000, rogue  # (about 2000 on a busy 2-core machine; `pico bench fuzz` sends more)
    # every kind of attack went out
    # tick, cmd, goal of each agent; states, beacons, cluster, broadcast, claims, map
    assert set(rogue["sent"]) == {f"/agv_{i}/{k}" for i in range(inst.n_agents) for k in ("tick", "cmd", "goal")} | {
        "/pico/states", "/pico/beacons", "/pico/cluster", "/pico/broadcast", "/pico/claims", "/map"} | (
        {"/pico/pushes"} if push else set())
    kinds = {k.split("/")[0] for k in rogue["kinds"]}
    assert {"garbage", "truncated", "replay", "copy", "stale", "future", "range", "nonfinite", "unknown",
            "spoof", "map_size", "map_value", "map_frame", "map_stale", "map_future", "map_garbage",
            "goal_offcentre", "goal_offmap", "goal_nan", "goal_frame", "goal_future", "goal_garbage"} <= kinds, kinds
    # the outcome is the clean run's, step for step
    want_paths, want = clean_run(model, inst, MAX_STEPS, overrides={"push": True} if push else None)
    for rec in res["cells"][0]["records"]:
        assert rec["complete"] and rec["ros"]["missing_commands"] == 0
        assert rec["paths"] == want_paths
        assert {k: rec[k] for k in ("SR", "CA", "MS", "CO")} == {k: want[k] for k in ("SR", "CA", "MS", "CO")}
    assert res["ros"]["agent_fallbacks"] == {}


def test_counts_agree_allows_only_a_small_transit_loss_of_rogue_messages():
    from pico_ros.fuzz import counts_agree

    want = {"accepted": 180, "own": 0, "dropped": {"bad_tag": 15, "malformed": 14, "replay": 11}}
    same = {"accepted": 180, "own": 0, "dropped": dict(want["dropped"])}
    one_lost = {**same, "dropped": {**want["dropped"], "replay": 10}}  # what a CI run saw
    assert counts_agree(same, want) and counts_agree(same, want, loss=0)
    assert counts_agree(one_lost, want) and not counts_agree(one_lost, want, loss=0)
    # a legitimate message lost or a forgery accepted: never
    assert not counts_agree({**same, "accepted": 179}, want)
    assert not counts_agree({**same, "accepted": 181, "dropped": one_lost["dropped"]}, want)
    # a reason counted more often than sent, or one the rogue never sent
    assert not counts_agree({**same, "dropped": {**want["dropped"], "replay": 12, "malformed": 13}}, want)
    assert not counts_agree({**same, "dropped": {**want["dropped"], "stale": 1, "replay": 10}}, want)
    # a whole reason not counted: 11 of 40 missing is far over 2 %
    assert not counts_agree({**same, "dropped": {"bad_tag": 15, "malformed": 14}}, want)
    # at most 2 % (at least one): 2 of 100 pass, 3 do not
    big = {"accepted": 0, "own": 0, "dropped": {"replay": 100}}
    assert counts_agree({**big, "dropped": {"replay": 98}}, big)
    assert not counts_agree({**big, "dropped": {"replay": 97}}, big)


def test_counts_agree_messages_sent_after_the_last_tick_may_be_missing():
    from pico_ros.fuzz import counts_agree

    want = {"accepted": 180, "own": 0, "dropped": {"no_tag": 22, "replay": 9}, "in_flight": {"no_tag": 1}}
    got = {"accepted": 180, "own": 0, "dropped": {"no_tag": 21, "replay": 9}}
    assert counts_agree(got, want, loss=0)  # the one after the last tick was not counted: fine
    assert counts_agree({**got, "dropped": {"no_tag": 22, "replay": 9}}, want, loss=0)  # or it was
    assert not counts_agree({**got, "dropped": {"no_tag": 20, "replay": 9}}, want, loss=0)
    assert not counts_agree({**got, "dropped": {"no_tag": 21, "replay": 8}}, want, loss=0)
