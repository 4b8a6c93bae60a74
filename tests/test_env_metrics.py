"""Golden metric values for scripted episodes, and the evaluator's aggregation."""
import numpy as np
import pytest

from sim.actions import EAST, NORTH, SOUTH, STAY, WEST
from sim.env import BatchEnv, max_steps_for
from sim.instance import Instance
from sim.metrics import aggregate


def tiny():
    grid = np.zeros((3, 3), dtype=bool)
    grid[1, 1] = True
    return Instance(grid, [[0, 0], [2, 0]], [[0, 2], [2, 2]], name="tiny")


SCRIPT = [
    [EAST, WEST],  # a1 off the map
    [EAST, EAST],  # a0 reaches its goal
    [SOUTH, NORTH],  # a0 leaves it again; a1 into the obstacle
    [NORTH, EAST],  # both on goal: success at t = 4
]


@pytest.mark.parametrize("rules", ["pico", "simultaneous"])
def test_scripted_episode_golden(rules):
    env = BatchEnv([tiny()], rules=rules, max_steps=10)
    for a in SCRIPT:
        assert not env.done[0]
        env.step([a])
    assert env.done[0]
    rec = env.records()[0]
    assert {k: rec[k] for k in ("CA", "CO", "OOB", "SR", "MS", "CR", "TM", "moves", "SOC")} == {
        "CA": 0, "CO": 1, "OOB": 1, "SR": 100.0, "MS": 4, "CR": 0.0, "TM": 8, "moves": 6, "SOC": 8}


def test_failed_episode_counts_to_limit_and_freezes():
    inst = Instance(np.zeros((1, 4), bool), [[0, 0], [0, 1]], [[0, 1], [0, 0]], name="swap")
    env = BatchEnv([inst, inst], rules="simultaneous", max_steps=3)
    for _ in range(5):  # steps after the end are ignored
        env.step([[EAST, WEST], [STAY, STAY]])
    for rec in env.records():
        assert rec["SR"] == 0.0 and rec["MS"] == 3 and rec["SOC"] == 6
    a, b = env.records()
    assert (a["CA"], a["TM"], a["CR"]) == (6, 6, 2.0)
    assert (b["CA"], b["TM"], b["CR"]) == (0, 0, 0.0)


def test_already_solved_episode():
    inst = Instance(np.zeros((2, 2), bool), [[0, 0]], [[0, 0]])
    env = BatchEnv([inst])
    assert env.done.all()
    rec = env.records()[0]
    assert (rec["SR"], rec["MS"], rec["SOC"]) == (100.0, 0, 0)


def test_aggregate_means():
    recs = [{"CA": 1, "CO": 0, "OOB": 0, "SR": 100.0, "MS": 10, "CR": 0.1, "TM": 5, "moves": 5, "SOC": 9},
            {"CA": 3, "CO": 2, "OOB": 1, "SR": 0.0, "MS": 256, "CR": 3 / 256, "TM": 7, "moves": 1, "SOC": 512}]
    agg = aggregate(recs)
    assert agg["episodes"] == 2 and agg["CA"] == 2.0 and agg["SR"] == 50.0 and agg["MS"] == 133.0


def test_max_steps_for_sizes():
    assert [max_steps_for(s) for s in (20, 80, 160)] == [256, 384, 512]


def test_env_rejects_mixed_batches():
    a = Instance(np.zeros((2, 2), bool), [[0, 0]], [[1, 1]])
    b = Instance(np.zeros((3, 3), bool), [[0, 0]], [[1, 1]])
    with pytest.raises(ValueError, match="share shape"):
        BatchEnv([a, b])
