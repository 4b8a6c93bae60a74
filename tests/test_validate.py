"""The solution validator (the oracle for every planner) and `pico replay`."""
import json

import numpy as np
import pytest

from sim import validate as v
from sim.commands.replay import replay
from sim.instance import Instance
from sim.movingai import save_instance


def corridor():
    # 2x3, free; agent 0 (0,0)->(0,2), agent 1 (1,2)->(1,0)
    return Instance(np.zeros((2, 3), bool), [[0, 0], [1, 2]], [[0, 2], [1, 0]], name="c")


def xy(*cells):
    return [[c, r] for r, c in cells]


GOOD = [xy((0, 0), (0, 1), (0, 2)), xy((1, 2), (1, 1), (1, 0))]


def test_valid_solution_and_costs():
    inst = corridor()
    joint = v.validate_paths(inst, GOOD)
    assert joint.shape == (2, 3, 2)
    assert v.plan_costs(inst, joint) == {"makespan": 2, "sum_of_costs": 4, "moves": 4}


def test_padding_and_free_goal_waits():
    inst = corridor()
    paths = [xy((0, 0), (0, 0), (0, 1), (0, 2)), xy((1, 2), (1, 1), (1, 0))]
    joint = v.validate_paths(inst, paths)
    assert joint.shape == (2, 4, 2) and joint[1, 3].tolist() == [1, 0]
    assert v.plan_costs(inst, joint) == {"makespan": 3, "sum_of_costs": 5, "moves": 4}


@pytest.mark.parametrize("paths,err,agent,time", [
    ([xy((0, 1), (0, 2)), GOOD[1]], v.WrongStart, 0, 0),
    ([xy((0, 0), (0, 1)), GOOD[1]], v.WrongGoal, 0, 1),
    ([xy((0, 0), (0, 2)), GOOD[1]], v.NonAdjacentMove, 0, 1),
    ([xy((0, 0), (-1, 0), (0, 0), (0, 1), (0, 2)), GOOD[1]], v.ObstacleMove, 0, 1),
    ([xy((0, 0), (0, 1), (0, 1), (0, 2)), xy((1, 2), (1, 1), (0, 1), (0, 0), (1, 0))], v.VertexConflict, 0, 2),
    ([xy((0, 0), (1, 0), (1, 1), (0, 1), (0, 2)), xy((1, 2), (1, 1), (1, 0))], v.SwapConflict, 0, 2),
    ([GOOD[0]], v.BadFormat, None, None),
    ([[[0, 0], "x"], GOOD[1]], v.BadFormat, 0, None),
])
def test_each_error(paths, err, agent, time):
    with pytest.raises(err) as e:
        v.validate_paths(corridor(), paths)
    assert (e.value.agent, e.value.time) == (agent, time)
    if agent is not None:
        assert f"agent {agent}" in str(e.value) or f"agents {agent}" in str(e.value)


def test_obstacle_cell_is_rejected():
    inst = Instance(np.array([[0, 1, 0], [0, 0, 0]], bool), [[0, 0]], [[0, 2]])
    with pytest.raises(v.ObstacleMove, match="obstacle at t=1"):
        v.validate_paths(inst, [xy((0, 0), (0, 1), (0, 2))])


def test_replay_metrics_both_rules():
    inst = corridor()
    for rules in ("pico", "simultaneous"):
        out = replay(inst, GOOD, rules)
        ex = out["executed"]
        assert out["plan"]["sum_of_costs"] == 4
        assert (ex["SR"], ex["MS"], ex["CA"], ex["TM"], ex["SOC"]) == (100.0, 2, 0, 4, 4)


def test_follow_in_wrong_id_order_is_delayed_under_pico():
    # agent 0 follows agent 1 east along a row: valid as a plan, but under `pico` agent 0 moves
    # first into a still-occupied cell, fails (one CA) and catches up one step later.
    inst = Instance(np.zeros((1, 4), bool), [[0, 0], [0, 1]], [[0, 2], [0, 3]])
    paths = [xy((0, 0), (0, 1), (0, 2)), xy((0, 1), (0, 2), (0, 3))]
    sim = replay(inst, paths, "simultaneous")["executed"]
    pico = replay(inst, paths, "pico")["executed"]
    assert (sim["MS"], sim["CA"]) == (2, 0)
    assert (pico["MS"], pico["CA"], pico["SR"]) == (3, 1, 100.0)


def test_replay_cli(tmp_path, capsys):
    from pico_ros.cli import main

    m, s = save_instance(corridor(), tmp_path, "c")
    p = tmp_path / "p.json"
    p.write_text(json.dumps({"paths": GOOD}))
    assert main(["replay", "--map", str(m), "--scen", str(s), "--paths", str(p)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] and out["executed"]["MS"] == 2
    p.write_text(json.dumps({"paths": [GOOD[0], xy((1, 2), (1, 0))]}))
    assert main(["replay", "--map", str(m), "--scen", str(s), "--paths", str(p)]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out == {"valid": False, "error": "NonAdjacentMove", "agent": 1, "time": 1,
                   "message": "agent 1 jumps from (x=2, y=1) to (x=0, y=1) at t=1"}
