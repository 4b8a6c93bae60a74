"""models.fleet_branch: counterfactual ranking labels for the priority head (`pico train fleet --method branch`)."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from models.export import LoadedModel, load_model
from models.fleet_branch import BranchHook, deltas, pair_labels, rank_loss, remaining_cost
from models.fleet_rl import FleetRLConfig, load_net, train_fleet
from models.policy import PicoPolicy, PolicyConfig
from sim.distance import distance_maps
from sim.env import BatchEnv
from sim.generate import GenConfig, generate
from sim.instance import Instance
from sim.paths import ROOT
from sim.settings import preset

MODEL = ROOT / "models" / "pico_default.pt"
TINY = FleetRLConfig(cells=((8, 0.2),), instances=1, iterations=2, epochs=1, method="branch",
                     heads=("priority_head",), branch_agents=2, horizon=6, branch_t0_max=3)


def test_deltas_and_pair_labels_exact():
    # one instance, M = 3: runs [base, up0, down0, up1, down1, up2, down2]
    cost = np.array([50.0, 40.0, 46.0, 45.0, 45.5, 48.0, 47.0])
    d = deltas(cost, 7, 3)
    np.testing.assert_array_equal(d, [[6.0, 0.5, -1.0]])
    agents = np.array([[9, 4, 2]])
    # pairs whose deltas differ by >= 1: (9, 4) 5.5, (9, 2) 7, (4, 2) 1.5; the larger delta wins
    assert pair_labels(agents, d, 1.0) == [(0, 9, 4), (0, 9, 2), (0, 4, 2)]
    assert pair_labels(agents, d, 2.0) == [(0, 9, 4), (0, 9, 2)]
    # an unbranched slot (-1) makes no label
    assert pair_labels(np.array([[9, -1, 2]]), d, 1.0) == [(0, 9, 2)]


def test_remaining_cost_sums_the_bfs_distances():
    grid = np.zeros((3, 4), dtype=bool)
    grid[1, 1] = True  # a wall
    inst = Instance(grid=grid, starts=np.array([[0, 0], [2, 3]]), goals=np.array([[2, 0], [2, 2]]))
    env = BatchEnv([inst])
    dist = distance_maps(grid, inst.goals)[None]
    assert remaining_cost(env, dist).tolist() == [3.0]  # 2 (down the left column) + 1


def _branched_run(seed: int, t0: int, m: int, horizon: int):
    inst = generate(GenConfig(size=12, density=0.2, n_agents=8), np.random.default_rng(seed))
    net = load_net(MODEL)
    model = LoadedModel(module=net, config=net.cfg)
    k = 1 + 2 * m
    env = BatchEnv([inst] * k, max_steps=t0 + horizon, trace=True)
    pol = PicoPolicy(model, PolicyConfig(priority="learned", settings=preset("fleet")))
    hook = BranchHook(env, t0, k, m, np.random.default_rng(1))
    pol.explore = hook
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    prios = []
    with torch.no_grad():
        while not env.done.all():
            env.step(pol.act(env, rng))
            prios.append(pol.last["priority"].copy())
    return inst, env, hook, prios


def test_branch_hook_changes_only_the_branched_priorities_at_t0():
    t0, m = 3, 2
    inst, env, hook, prios = _branched_run(5, t0, m, 8)
    trace = np.stack(env.trace)  # (T+1, K, N, 2)
    assert hook.same and (hook.agents >= 0).all()
    # every run is the base run up to t0 (the step of t0 moves them apart, not before)
    assert (trace[: t0 + 1] == trace[: t0 + 1, :1]).all()
    p = prios[t0]
    base = p[0]
    np.testing.assert_array_equal(hook.prio[0], base)
    for j, a in enumerate(hook.agents[0]):
        up, down = p[2 * j + 1], p[2 * j + 2]
        assert up[a] > base.max() and down[a] < base.min()
        others = np.arange(8) != a
        np.testing.assert_array_equal(up[others], base[others])
        np.testing.assert_array_equal(down[others], base[others])
    # the features kept are run 0's at t0: its priority head gives its priorities
    net = load_net(MODEL)
    with torch.no_grad():
        np.testing.assert_allclose(net.priority_head(hook.feats[0]).squeeze(-1).numpy(), base, rtol=1e-5, atol=1e-6)
    # the branched agents contend: off their goal with another agent within 2 cells at t0
    pos, goals = trace[t0, 0], inst.goals
    for a in hook.agents[0]:
        assert (pos[a] != goals[a]).any() and np.abs(pos - pos[a]).sum(-1)[np.arange(8) != a].min() <= 2


def test_rank_loss_pushes_the_winner_up():
    head = torch.nn.Linear(3, 1)
    torch.nn.init.zeros_(head.weight)
    torch.nn.init.zeros_(head.bias)
    win, lose = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[0.0, 1.0, 0.0]])
    loss = rank_loss(head, win, lose)
    assert loss.item() == pytest.approx(np.log(2.0))
    loss.backward()
    # d loss / d w = -sigmoid(0) (win - lose): descent raises the winner's weight, lowers the loser's
    np.testing.assert_allclose(head.weight.grad.numpy(), [[-0.5, 0.5, 0.0]])


def test_method_branch_trains_only_the_priority_head_and_resumes(tmp_path):
    with pytest.raises(ValueError, match="priority_head"):
        FleetRLConfig(method="branch")
    train_fleet(tmp_path, TINY, MODEL, progress=False, snapshot_every=2)
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert len(ck["buffer"]["win"]) == rows[-1]["labels"] == sum(r["new"] for r in rows)
    snap, shipped = load_model(tmp_path / "model_it2.pt").module.state_dict(), load_net(MODEL)
    for name, w in shipped.state_dict().items():
        same = torch.equal(snap[f"net.{name}"], w)
        assert same == (not name.startswith("priority_head") or rows[-1]["labels"] == 0), name
    train_fleet(tmp_path, replace(TINY, iterations=3), MODEL, resume=True, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert len(ck["buffer"]["win"]) == sum(r["new"] for r in rows)


def test_pico_train_fleet_method_branch_command(tmp_path, capsys):
    from pico_ros.cli import main

    args = ["train", "fleet", "--method", "branch", "--init", str(MODEL), "--out", str(tmp_path), "--cells", "8:0.2",
            "--instances", "1", "--epochs", "1", "--branch-agents", "2", "--horizon", "4", "--branch-t0-max", "2",
            "--iterations", "1", "--quiet", "--threads", "1"]
    assert main(args) == 1  # without --heads priority_head
    assert "priority_head" in capsys.readouterr().err
    assert main(args + ["--heads", "priority_head"]) == 0
    assert load_model(tmp_path / "model.pt").card["fleet_rl"]["method"] == "branch"
