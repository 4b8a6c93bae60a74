"""Training smoke tests on tiny budgets: runs, overfits, resumes, exports, evaluates."""
import json

import numpy as np
import pytest
import torch

from models.datagen import DataGenConfig, generate_dataset
from models.dataset import SampleConfig, expert_episode, load_dir
from sim.rules import step
from models.train import NETS, TrainConfig, export_checkpoint, make_batch, train

SMALL = SampleConfig(sides=((10, 1.0),), agents=((4, 1.0),), max_density=0.1)


def tiny(**kw):
    base = dict(net=NETS["tiny"], agents_per_batch=8, chunk=8, val_every_s=1e9, checkpoint_every_s=1e9,
                log_every=1, threads=1, val_fraction=0.0)
    return TrainConfig(**(base | kw))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    generate_dataset(root, DataGenConfig(episodes=3, seed=1, shard_size=3, workers=1, sample=SMALL), progress=False)
    return root


def rows(run, split="train"):
    return [r for r in map(json.loads, (run / "log.jsonl").read_text().splitlines()) if r["split"] == split]


def test_make_batch_pads_and_masks():
    eps = [expert_episode(SMALL, np.random.default_rng([3, i])) for i in range(2)]
    b = make_batch(eps)
    t = max(e.length for e in eps)
    assert b.obs.shape == (t, 2, 4, 4, 11, 11)
    assert b.mask.sum().item() == sum(e.length * 4 for e in eps)
    assert torch.equal(b.action[: eps[0].length, 0], torch.from_numpy(eps[0].action.astype(np.int64)))


def test_twenty_iterations_then_resume(data, tmp_path):
    run = tmp_path / "run"
    card = train(data, run, tiny(iterations=20), progress=False)
    assert card["optimizer_steps"] >= 20 and (run / "checkpoint.pt").is_file()
    first = rows(run)
    assert all(np.isfinite(r["loss"]) for r in first)
    card = train(data, run, tiny(iterations=30), resume=True, progress=False)
    assert card["optimizer_steps"] >= 30
    assert rows(run)[len(first)]["step"] > first[-1]["step"]  # resumed, not restarted
    with pytest.raises(ValueError, match="another network config"):
        train(data, run, tiny(iterations=40, net=NETS["default"]), resume=True, progress=False)


def test_loss_goes_down_on_tiny_overfit_set(tmp_path):
    eps = [expert_episode(SMALL, np.random.default_rng([4, 0]))]
    train(None, tmp_path, tiny(iterations=60, lr=1e-2, ema=0.5), progress=False, episodes=eps)
    r = rows(tmp_path)
    assert np.mean([x["loss"] for x in r[-5:]]) < 0.6 * np.mean([x["loss"] for x in r[:3]])


def test_export_loads_and_pico_eval_runs(data, tmp_path):
    from models.export import load_model
    from pico_ros.cli import main
    from sim.generate import GenConfig, generate
    from sim.movingai import save_instance

    train(data, tmp_path / "run", tiny(iterations=4), progress=False)
    model = tmp_path / "m.pt"
    export_checkpoint(tmp_path / "run" / "checkpoint.pt", model)
    loaded = load_model(model)
    assert loaded.config == NETS["tiny"] and loaded.card["optimizer_steps"] >= 4
    suite = tmp_path / "suite" / "4agents_density0"
    rng = np.random.default_rng(0)
    for k in range(2):
        save_instance(generate(GenConfig(10, 0.0, 4), rng), suite, f"i{k}")
    out = tmp_path / "eval.json"
    assert main(["eval", "--planner", "pico", "--model", str(model), "--suite", str(suite.parent),
                 "--quiet", "--max-steps", "16", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["cells"][0]["episodes"] == 2


def test_dagger_episodes_start_where_the_policy_went(data, tmp_path):
    from models.dagger import dagger_episode
    from models.policy import PicoPolicy

    train(data, tmp_path / "run", tiny(iterations=2), progress=False)
    model = tmp_path / "m.pt"
    export_checkpoint(tmp_path / "run" / "checkpoint.pt", model)
    e = dagger_episode(PicoPolicy(str(model)), SMALL, np.random.default_rng(0), max_policy_steps=8)
    assert e.success and (e.pos[-1] == e.goals).all() and e.pos.shape[1] == 4
    again = dagger_episode(PicoPolicy(str(model)), SMALL, np.random.default_rng(0), max_policy_steps=8)
    np.testing.assert_array_equal(again.pos, e.pos)  # deterministic by seed
    # datagen with the policy running --unstick: recorded in the folder's meta, resumable
    out = tmp_path / "dag"
    cfg = DataGenConfig(episodes=2, seed=2, shard_size=1, workers=1, sample=SMALL, policy=str(model),
                        max_policy_steps=6, policy_unstick=1)
    meta = generate_dataset(out, cfg, progress=False)
    assert meta["policy_unstick"] == 1 and len(list(out.glob("shard_*.npz"))) == 2
    assert generate_dataset(out, cfg, progress=False)["new_samples"] == 0
    with pytest.raises(ValueError, match="another config"):
        generate_dataset(out, DataGenConfig(**{**cfg.__dict__, "policy_unstick": 0}), progress=False)


def test_shielded_self_play_episodes(data, tmp_path):
    """`pico datagen --policy M --policy-shield BETA`: whole episodes of the shielded policy,
    labelled with the actions it executed, which replay without a collision."""
    from models.dagger import shielded_episode
    from models.policy import PicoPolicy, PolicyConfig
    from sim.settings import Settings

    train(data, tmp_path / "run", tiny(iterations=2), progress=False)
    model = tmp_path / "m.pt"
    export_checkpoint(tmp_path / "run" / "checkpoint.pt", model)
    pol = PicoPolicy(str(model), PolicyConfig(settings=Settings(unstick=2, shield=True, shield_beta=3.0)))
    e = shielded_episode(pol, SMALL, np.random.default_rng(1))
    pos = e.pos[0].astype(np.int64)[None]
    for k in range(e.length):  # the labels are the executed joint actions: no bump, same positions
        pos, ev = step(e.grid[None], pos, e.action[k][None].astype(np.int64), "pico")
        assert (ev[0] <= 1).all()
        np.testing.assert_array_equal(pos[0], e.pos[k + 1])
    assert e.success == bool((e.pos[-1] == e.goals).all())
    out = tmp_path / "self"
    cfg = DataGenConfig(episodes=2, seed=2, shard_size=1, workers=1, sample=SMALL, policy=str(model),
                        policy_unstick=2, policy_shield=3.0)
    meta = generate_dataset(out, cfg, progress=False)
    assert meta["policy_shield"] == 3.0 and len(load_dir(out)) == 2
    with pytest.raises(ValueError, match="another config"):
        generate_dataset(out, DataGenConfig(**{**cfg.__dict__, "policy_shield": None}), progress=False)


def test_still_steps_counts_consecutive_stays():
    from models.train import still_steps

    # agent 0: moves, stays 3 steps, moves; agent 1 never moves
    p0 = [(0, 0), (0, 1), (0, 1), (0, 1), (0, 1), (1, 1)]
    pos = np.array([[a, (5, 5)] for a in p0])
    assert still_steps(pos).tolist() == [[0, 0], [0, 1], [1, 2], [2, 3], [3, 4], [0, 5]]


def test_make_batch_flags_stuck_steps_off_the_goal_only():
    from models.dataset import Episode

    # one corridor row: agent 0 waits 3 steps off its goal, then moves; agent 1 waits on its goal
    grid = np.zeros((1, 6), bool)
    pos = np.array([[(0, 0), (0, 5)]] * 4 + [[(0, 1), (0, 5)]])  # T+1 = 5
    e = Episode(grid, np.array([(0, 3), (0, 5)]), pos, np.array([[0, 0]] * 3 + [[1, 0]]),
                np.zeros((4, 2), np.uint8), np.zeros((4, 2), np.uint8))
    b = make_batch([e], fov=3, stuck_after=2)
    assert b.stuck[:, 0].tolist() == [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]


def test_stuck_weight_reweights_the_action_loss_exactly():
    from models.train import chunk_losses

    eps = [expert_episode(SMALL, np.random.default_rng([3, 0]))]
    b = make_batch(eps, stuck_after=1)
    t, g, n = b.mask.shape
    b.stuck = torch.zeros_like(b.mask)
    b.stuck[0, 0, 0] = 1.0
    rng = np.random.default_rng(0)
    out = {k: torch.from_numpy(rng.normal(size=(t, g, n) + ((5,) if k == "policy" else ())).astype(np.float32))
           for k in ("policy", "priority", "blocking", "on_goal")}
    ce = torch.nn.functional.cross_entropy(out["policy"].flatten(0, 2), b.action.flatten(), reduction="none")
    w = torch.ones(t * g * n)
    w[0] = 5.0
    _, plain = chunk_losses(out, b, slice(0, t), 0.5)
    _, weighted = chunk_losses(out, b, slice(0, t), 0.5, stuck_weight=5.0)
    assert torch.isclose(plain["ce"], ce.mean())
    assert torch.isclose(weighted["ce"], (ce * w).sum() / w.sum())
    assert torch.isclose(weighted["stuck_fraction"], torch.tensor(1.0 / (t * g * n)))


def test_move_dist_and_the_score_bias_loss_are_exact():
    from models.dataset import label_episode
    from models.train import chunk_losses

    # 1x4 corridor, one agent at column 1 with its goal at column 3; a second agent on its goal at column 0
    grid = np.zeros((1, 4), bool)
    goals = np.array([[0, 3], [0, 0]])
    e = label_episode(grid, goals, np.array([[[0, 1], [0, 0]], [[0, 2], [0, 0]]]), np.array([[1, 0]]))
    b = make_batch([e])
    # actions stay, east, south, west, north (sim.actions): off the map (or a wall) counts 5, capped
    assert b.move_dist[0, 0, 0].tolist() == [0.0, -1.0, 5.0, 1.0, 5.0]
    assert b.move_dist[0, 0, 1].tolist() == [0.0, 1.0, 5.0, 5.0, 5.0]  # (other agents do not count)
    logits = torch.tensor([[[[0.0, 0.0, 1.0, 2.0, 0.0], [0.0] * 5]]])
    out = {"policy": logits, **{k: torch.zeros(1, 1, 2) for k in ("priority", "blocking", "on_goal")}}
    _, plain = chunk_losses(out, b, slice(0, 1), 0.5)
    _, biased = chunk_losses(out, b, slice(0, 1), 0.5, score_bias=2.0)
    ce = torch.nn.functional.cross_entropy
    want0 = ce(logits[0, 0, :1] - 2.0 * b.move_dist[0, 0, :1], torch.tensor([1]))
    want1 = ce(torch.zeros(1, 5) - 2.0 * b.move_dist[0, 0, 1:], torch.tensor([0]))
    assert torch.isclose(biased["ce"], (want0 + want1) / 2)
    assert plain["acc_action"] == 0.5  # agent 0's logits alone pick west, agent 1's stay
    assert biased["acc_action"] == 1.0  # the bias makes east agent 0's argmax
