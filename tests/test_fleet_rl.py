"""models.fleet_rl: the fleet-setting RL stage (`pico train fleet`)."""
from __future__ import annotations

import json

import numpy as np
import torch

from models.export import LoadedModel, load_model
from models.fleet_rl import (HEADS, FleetRLConfig, advantages, best_runs, imitate, load_net, log_probs, rollout,
                             train_fleet, trainable)
from models.policy import make_planner
from sim.env import BatchEnv
from sim.generate import GenConfig, generate
from sim.paths import ROOT

MODEL = ROOT / "models" / "pico_default.pt"
TINY = FleetRLConfig(cells=((8, 0.2),), instances=1, rollouts=2, max_steps=32, iterations=2, epochs=1)


def greedy_fleet_run(inst, max_steps: int) -> BatchEnv:
    """The instance run by `pico eval --preset fleet`'s pipeline, seed 0; the finished env."""
    env = BatchEnv([inst], max_steps=max_steps)
    pol, rng = make_planner({"model": str(MODEL), "preset": "fleet"}), np.random.default_rng(0)
    pol.reset(env, rng)
    while not env.done.all():
        env.step(pol.act(env, rng))
    return env


def test_advantages_group_baseline_exact():
    # 1 instance, K=2 runs, 2 agents: agent 0 costs 4 then 2, agent 1 costs 6 in both
    cost = np.array([[4.0, 6.0], [2.0, 6.0]])
    own = np.array([[1.0, 0.0], [-1.0, 0.0]])  # c - mean over the runs
    team = np.array([[1.0], [-1.0]]) / 2        # (C - mean C) / N: C = 10, 8
    raw = -(0.5 * own + 0.5 * team)
    np.testing.assert_allclose(advantages(cost, 2, 0.5), raw / raw.std(), rtol=1e-6)
    # runs of one instance that cost the same teach nothing
    assert np.abs(advantages(np.array([[3.0, 5.0], [3.0, 5.0]]), 2, 0.5)).max() < 1e-6


def test_exploration_off_is_the_greedy_fleet_policy():
    """With no temperature and no noise the training rollout is `pico eval --preset fleet`."""
    inst = generate(GenConfig(size=12, density=0.2, n_agents=8), np.random.default_rng(3))
    cfg = FleetRLConfig(rollouts=1, max_steps=48, tau=1e-6, sigma=1e-9)
    net = load_net(MODEL)
    d, cost, success, makespan = rollout(net, LoadedModel(module=net, config=net.cfg), [inst], cfg,
                                         np.random.default_rng(0))
    env = greedy_fleet_run(inst, 48)
    np.testing.assert_array_equal(cost, env.last_off + 1)
    assert (success, makespan) == (env.success, env.makespan)
    assert d["act"].shape == d["own"].shape == (d["feats"].shape[0],) and d["feats"].shape[0] == 8 * int(makespan[0])


def test_log_probs_finite_for_forced_moves_and_match_the_sampler():
    inst = generate(GenConfig(size=12, density=0.2, n_agents=8), np.random.default_rng(4))
    net = load_net(MODEL)
    d, *_ = rollout(net, LoadedModel(module=net, config=net.cfg), [inst], TINY, np.random.default_rng(1))
    move, prio = log_probs(net, d, TINY)
    assert torch.isfinite(move).all() and torch.isfinite(prio).all()
    # the priority's log-density is that of the noise drawn
    np.testing.assert_allclose(prio.detach().numpy(), -0.5 * (d["noise"].numpy() / TINY.sigma) ** 2, rtol=1e-4,
                               atol=1e-4)


def test_only_the_decision_heads_train():
    net = load_net(MODEL)
    params = trainable(net)
    want = sum(p.numel() for n in HEADS for p in getattr(net, n).parameters())
    assert sum(p.numel() for p in params) == want
    assert not any(p.requires_grad for p in net.trunk.parameters()) and not net.lstm.weight_hh_l0.requires_grad


def test_train_fleet_checkpoints_resumes_and_snapshots(tmp_path):
    train_fleet(tmp_path, TINY, MODEL, progress=False, snapshot_every=1)
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert ck["iteration"] == 2 and ck["card"]["init"] == str(MODEL)
    snap = load_model(tmp_path / "model_it2.pt")
    assert snap.card["iteration"] == 2
    # the trunk is the shipped one, the heads moved
    shipped = load_net(MODEL)
    assert torch.equal(snap.module.state_dict()["net.trunk.0.weight"], shipped.trunk[0].weight)
    assert not torch.equal(snap.module.state_dict()["net.policy_head.weight"], shipped.policy_head.weight)
    # resume: one more iteration continues the log and the count
    from dataclasses import replace
    train_fleet(tmp_path, replace(TINY, iterations=3), MODEL, resume=True, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]


def test_pico_train_fleet_command(tmp_path, capsys):
    from pico_ros.cli import main

    assert main(["train", "fleet", "--out", str(tmp_path)]) == 2
    assert "--init" in capsys.readouterr().err
    assert main(["train", "fleet", "--init", str(MODEL), "--out", str(tmp_path), "--cells", "64-0.2"]) == 1
    assert main(["train", "fleet", "--init", str(MODEL), "--out", str(tmp_path), "--iterations", "1",
                 "--cells", "8:0.2", "--rollouts", "2", "--instances", "1", "--epochs", "1", "--quiet",
                 "--threads", "1"]) == 0
    assert load_model(tmp_path / "model.pt").card["iteration"] == 1


def test_priority_only_keeps_the_moves_greedy():
    from dataclasses import replace

    inst = generate(GenConfig(size=12, density=0.2, n_agents=8), np.random.default_rng(3))
    cfg = FleetRLConfig(rollouts=1, max_steps=48, tau=1.0, sigma=1e-9, heads=("priority_head",))
    assert not cfg.samples_moves and replace(cfg, heads=("policy_head",)).samples_moves
    net = load_net(MODEL)
    d, cost, *_ = rollout(net, LoadedModel(module=net, config=net.cfg), [inst], cfg, np.random.default_rng(0))
    assert not d["own"].any()  # no move is the sampler's: none trains
    env = greedy_fleet_run(inst, 48)
    np.testing.assert_array_equal(cost, env.last_off + 1)
    params = trainable(net, cfg.heads)
    assert sum(p.numel() for p in params) == net.priority_head.weight.numel() + 1


def test_best_runs_exact():
    # 2 instances, K=3 runs each (the first the greedy one), 2 agents
    cost = np.array([[5, 5], [4, 5], [3, 3],      # instance 0: run 2 is cheapest but unsolved
                     [2, 2], [3, 1], [9, 9.0]])   # instance 1: run 1 ties the greedy run's 4
    success = np.array([True, True, False, True, True, False])
    np.testing.assert_array_equal(best_runs(cost, success, 3), [1])
    success[2] = True
    np.testing.assert_array_equal(best_runs(cost, success, 3), [2])
    assert len(best_runs(cost[:3], np.array([True, False, False]), 3)) == 0  # greedy best: nothing to learn


def test_method_best_runs_the_first_rollout_greedily_and_imitates_the_best():
    """The first run of each instance is `pico eval --preset fleet`'s; the others explore; an
    iteration moves the heads only towards a run that beat it."""
    inst = generate(GenConfig(size=12, density=0.2, n_agents=8), np.random.default_rng(3))
    cfg = FleetRLConfig(rollouts=3, max_steps=48, tau=1.0, sigma=0.5, method="best", epochs=1)
    net = load_net(MODEL)
    d, cost, success, makespan = rollout(net, LoadedModel(module=net, config=net.cfg), [inst], cfg,
                                         np.random.default_rng(0))
    env = greedy_fleet_run(inst, 48)
    np.testing.assert_array_equal(cost[0], (env.last_off + 1)[0])
    assert makespan[0] == env.makespan[0]
    first = d["episode"] == 0
    assert (d["noise"][first] == 0).all() and (d["noise"][~first] != 0).all()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    optim = torch.optim.Adam(trainable(net), lr=1e-3)
    stats = imitate(net, optim, d, np.array([1]), cfg, np.random.default_rng(0))
    assert stats["imitated"] == 1 and stats["own_moves"] > 0
    assert not torch.equal(net.priority_head.weight, before["priority_head.weight"])
    assert torch.equal(net.trunk[0].weight, before["trunk.0.weight"])
    assert imitate(net, optim, d, np.array([], np.int64), cfg, np.random.default_rng(0))["imitated"] == 0
    with np.testing.assert_raises(ValueError):
        FleetRLConfig(method="best", rollouts=1)
