"""The RL stage (models.rl): returns, sampling, the loss, rollouts, and a tiny training run."""
import json

import numpy as np
import pytest
import torch

from models.datagen import DataGenConfig, generate_dataset
from models.dataset import SampleConfig
from models.network import PicoNet
from models.rl import RLConfig, Runner, discounted_returns, sample_actions, sample_batch, segment_loss, train_rl
from models.train import NETS, export_checkpoint
from sim.env import BatchEnv

SMALL = SampleConfig(sides=((10, 1.0),), agents=((4, 1.0),), max_density=0.1)


def tiny(**kw):
    base = dict(sample=SMALL, agents_per_batch=8, rollout=8, max_steps=24, threads=1, checkpoint_every_s=1e9,
                iterations=1)
    return RLConfig(**(base | kw))


def test_discounted_returns_exact_and_cut_at_episode_end():
    reward = np.array([[[1.0]], [[2.0]], [[3.0]]])  # (T=3, G=1, N=1)
    boot = np.array([[10.0]])
    ended = np.zeros((3, 1), bool)
    got = discounted_returns(reward, ended, boot, 0.5)
    np.testing.assert_allclose(got[:, 0, 0], [1 + 0.5 * (2 + 0.5 * (3 + 0.5 * 10)), 2 + 0.5 * (3 + 5), 3 + 5])
    ended[1] = True  # the episode ended on step 1: no value flows back across it
    got = discounted_returns(reward, ended, boot, 0.5)
    np.testing.assert_allclose(got[:, 0, 0], [1 + 0.5 * 2, 2, 3 + 5])


def test_sample_actions_only_valid_and_follow_the_softmax():
    rng = np.random.default_rng(0)
    logits = torch.tensor([[0.0, 0.0, np.log(3.0), 5.0, 0.0]]).repeat(20000, 1)
    valid = np.array([[True, False, True, False, True]]).repeat(20000, 0)
    a = sample_actions(logits, valid, rng)
    assert set(np.unique(a)) <= {0, 2, 4}
    freq = np.bincount(a, minlength=5) / len(a)
    np.testing.assert_allclose(freq[[0, 2, 4]], [0.2, 0.6, 0.2], atol=0.02)
    assert np.array_equal(a, sample_actions(logits, valid, np.random.default_rng(0)))  # by seed


def _runner(seed=0, cfg=None):
    cfg = cfg or tiny()
    rng = np.random.default_rng(seed)
    env = BatchEnv(sample_batch(cfg, rng), rules="pico", max_steps=cfg.max_steps)
    torch.manual_seed(0)
    net = PicoNet(NETS["tiny"])
    return Runner(env, cfg, net.cfg.hidden), net, rng


def test_sample_batch_same_shape_and_count():
    cfg = tiny(sample=SampleConfig(sides=((10, 0.5), (12, 0.5)), agents=((4, 0.5), (8, 0.5)), max_density=0.3),
               agents_per_batch=16)
    for s in range(5):
        insts = sample_batch(cfg, np.random.default_rng(s))
        assert len({(i.grid.shape, i.n_agents) for i in insts}) == 1
        assert len(insts) == 16 // insts[0].n_agents


def test_segment_shapes_masks_and_determinism():
    runner, net, rng = _runner()
    seg = runner.segment(net, rng)
    t, g, n = seg.action.shape
    assert (t, g, n) == (8, 2, 4) and seg.obs.shape == (8, 2, 4, 4, 11, 11) and seg.routing.shape == (8, 2, 4, 4)
    assert seg.valid[np.arange(t)[:, None, None], np.arange(g)[None, :, None], np.arange(n), seg.action.numpy()].all()
    # Each reward is a base reward minus whole blocking penalties (valid-only sampling still collides
    # under the pico rules when a lower-id agent takes the cell first).
    frac = np.round(-seg.reward, 4) % 1.0
    assert np.isin(np.round(frac, 4), [0.0, 0.3, 0.5]).all()
    torch.testing.assert_close(seg.routing.sum(-1), torch.ones(t, g, n))
    # Play to the end: after an episode ends its steps are masked and carry no reward.
    while not runner.env.done.all():
        runner.segment(net, rng)
    assert runner.env.t == 24 or runner.env.success.all()
    again, net2, rng2 = _runner()
    assert torch.equal(again.segment(net2, rng2).action, seg.action)


def test_loss_is_finite_and_policy_gradient_raises_good_actions():
    runner, net, rng = _runner()
    seg = runner.segment(net, rng)
    loss, m = segment_loss(net, seg, tiny())
    loss.backward()
    assert np.isfinite(m["loss"]) and all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)
    # With a large positive return on every step, a policy-only step makes the taken actions likelier.
    seg.reward[:] = 50.0
    cfg = tiny(value_coef=0.0, valid_coef=0.0, blocking_coef=0.0, on_goal_coef=0.0, entropy_coef=0.0,
                normalize_advantages=False)
    logp = lambda: torch.log_softmax(net(seg.obs, seg.goal_vec, seg.routing, seg.h0, seg.c0)["policy"], -1) \
        .gather(-1, seg.action.unsqueeze(-1)).sum().item()
    before = logp()
    opt = torch.optim.SGD(net.parameters(), lr=1e-3)
    opt.zero_grad()
    segment_loss(net, seg, cfg)[0].backward()
    opt.step()
    assert logp() > before
    # With the policy term off (critic warm-up) the policy loss contributes nothing.
    l_off, _ = segment_loss(net, seg, cfg, policy_on=False)
    assert l_off.item() == 0.0


def test_sampling_all_actions_bumps_and_pays_for_it():
    cfg = tiny(sample_valid_only=False, sample=SampleConfig(sides=((6, 1.0),), agents=((8, 1.0),), max_density=0.3))
    runner, net, rng = _runner(cfg=cfg)
    segs = [runner.segment(net, rng) for _ in range(3)]
    picked_invalid = any((~s.valid[np.arange(len(s.action))[:, None, None], np.arange(s.action.shape[1])[None, :, None],
                                    np.arange(s.action.shape[2]), s.action.numpy()]).any() for s in segs)
    assert picked_invalid and all(s.support.all() for s in segs)
    assert min(s.reward.min() for s in segs) <= -2.0  # a bump costs the collision reward
    loss, m = segment_loss(net, segs[0], cfg)
    loss.backward()
    assert np.isfinite(m["loss"])


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("rldata")
    generate_dataset(root, DataGenConfig(episodes=2, seed=1, shard_size=2, workers=1, sample=SMALL), progress=False)
    return root


def test_train_rl_runs_resumes_and_exports(data, tmp_path):
    run = tmp_path / "rl"
    card = train_rl(run, tiny(iterations=4, il_prob=1.0, critic_warmup=2), data_dirs=[data], progress=False,
                    net_cfg=NETS["tiny"])
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert card["optimizer_steps"] == 4 and sum(r["split"] == "rl" for r in rows) == 4
    assert any(r["split"] == "episode" for r in rows) and any(r["split"] == "il" for r in rows)
    assert all(np.isfinite(r["loss"]) for r in rows if r["split"] in ("rl", "il"))
    card = train_rl(run, tiny(iterations=7, il_prob=1.0), data_dirs=[data], resume=True, progress=False)
    assert card["optimizer_steps"] == 7
    # A second run from the first's weights (--init), then the export loads like any model.
    card = train_rl(tmp_path / "rl2", tiny(iterations=2, il_prob=0.0), init=run / "checkpoint.pt", progress=False)
    assert card["init"].endswith("checkpoint.pt")
    from models.export import load_model
    export_checkpoint(tmp_path / "rl2" / "checkpoint.pt", tmp_path / "m.pt")
    assert load_model(tmp_path / "m.pt").card["stage"] == "rl"


def test_pico_train_rl_command(data, tmp_path):
    from models.export import load_model
    from pico_ros.cli import main

    out = tmp_path / "cli"
    assert main(["train", "rl", "--out", str(out), "--net", "tiny", "--iterations", "2", "--agents-per-batch", "16",
                 "--rollout", "4", "--il-prob", "1", "--data", str(data), "--quiet", "--threads", "1"]) == 0
    assert load_model(out / "model.pt").card["optimizer_steps"] == 2
    assert main(["train", "il", "--out", str(tmp_path / "x"), "--quiet"]) == 2  # il needs --data
