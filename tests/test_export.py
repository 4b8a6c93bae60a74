"""Export: the TorchScript module == the eager model; the card; the loader's errors."""
import json
import warnings

import pytest
import torch

from models.config import NetConfig
from models.export import card_path, export, load_model
from models.network import PicoNet

CFG = NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(3)
    net = PicoNet(CFG).eval()
    path = tmp_path_factory.mktemp("m") / "tiny.pt"
    export(net, path, {"seed": 3, "data": "none (random init)"})
    return net, path


def test_exported_equals_eager(exported):
    net, path = exported
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the loader must not leak torch.jit deprecation warnings
        model = load_model(path)
    g = torch.Generator().manual_seed(4)
    obs = (torch.rand(7, 4, 11, 11, generator=g) < 0.3).float()
    goal = torch.randn(7, 3, generator=g)
    h, c = torch.randn(7, 32, generator=g), torch.randn(7, 32, generator=g)
    recv = torch.randn(7, 8, generator=g)
    with torch.no_grad():
        want = net.encode(obs, goal, h, c)
        got = model.module.encode(obs, goal, h, c)
        for w, x in zip(want, got):
            assert torch.allclose(w, x, atol=1e-6)
        assert torch.allclose(model.module.act(want[0], recv), net.act(want[0], recv), atol=1e-6)
        assert torch.allclose(model.module.aggregate(recv), recv.mean(0), atol=1e-6)
        one = model.module.encode(obs[:1], goal[:1], h[:1], c[:1])  # one agent, as a ROS node runs it
        assert torch.allclose(one[1], want[1][:1], atol=1e-5)


def test_card_beside_the_file(exported):
    _, path = exported
    cp = card_path(path)
    assert cp.name == "tiny.card.json"
    card = json.loads(cp.read_text())
    assert card["seed"] == 3 and card["data"] == "none (random init)"
    assert NetConfig.from_dict(card["config"]) == CFG
    assert set(card) >= {"git_commit", "train_wall_time_s", "eval", "format"}
    model = load_model(path)
    assert model.config == CFG and model.hidden_size == 32 and model.message_size == 8
    # Evaluators add their figures to the card beside the file; the loader sees them.
    card["eval"] = {"20x20": {"SR": 1.0}}
    cp.write_text(json.dumps(card))
    assert load_model(path).card["eval"] == {"20x20": {"SR": 1.0}}


def test_loader_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a PICO"):
        load_model(bad)
    other = tmp_path / "other.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(other))
    with pytest.raises(ValueError, match="not a PICO model file"):
        load_model(other)


# ---- the policy pipeline on an exported (random-init) model -----------------------------------

import numpy as np  # noqa: E402

from models import cbrp  # noqa: E402
from models.policy import (AgentPolicy, PicoPolicy, PolicyConfig, make_heuristic_planner, make_planner,  # noqa: E402
                           valid_actions)
from sim.distance import distance_maps  # noqa: E402
from sim.pibt import ShieldConfig  # noqa: E402
from sim.settings import Settings  # noqa: E402
from sim.env import BatchEnv  # noqa: E402
from sim.instance import Instance  # noqa: E402


def random_instance(seed, side=12, n=8, density=0.15):
    rng = np.random.default_rng(seed)
    grid = rng.random((side, side)) < density
    free = np.argwhere(~grid)
    cells = free[rng.permutation(len(free))[: 2 * n]]
    return Instance(grid, cells[:n], cells[n:], name=f"rand{seed}")


def rollout(model, cfg, seed, steps=12, batch=2):
    env = BatchEnv([random_instance(seed + k) for k in range(batch)], max_steps=steps)
    pol = PicoPolicy(model, cfg)
    rng = np.random.default_rng(seed)
    pol.reset(env, rng)
    acts, roles = [], []
    while not env.done.all():
        a = pol.act(env, rng)
        acts.append(a)
        roles.append(pol.state.role.copy())
        env.step(a)
    return np.stack(acts), np.stack(roles), env.pos.copy()


@pytest.mark.parametrize("priority", ["learned", "heuristic"])
def test_policy_deterministic_by_seed(exported, priority):
    model = load_model(exported[1])
    cfg = PolicyConfig(priority=priority)
    a1, r1, p1 = rollout(model, cfg, seed=5)
    a2, r2, p2 = rollout(model, cfg, seed=5)
    assert np.array_equal(a1, a2) and np.array_equal(r1, r2) and np.array_equal(p1, p2)
    assert a1.shape == (12, 2, 8) and ((a1 >= 0) & (a1 < 5)).all()
    assert (r1[-1] == cbrp.HEAD).any()  # an election happened


COORDINATED = PolicyConfig(settings=Settings(unstick=3, yield_after=1, coordinate=True, goal_bias=1.0, make_way=True, learn_distance=True))


@pytest.mark.parametrize("cfg", [PolicyConfig(cbrp=cbrp.CBRPConfig(rounds_per_step=2), settings=Settings(mask=True)),
                                 PolicyConfig(settings=Settings(unstick=1)), COORDINATED], ids=["mask", "unstick", "coordinate"])
def test_per_agent_pipeline_equals_batched(exported, cfg):
    model = load_model(exported[1])
    forced = 0
    inst = random_instance(11, side=10, n=6)
    env, env2 = BatchEnv([inst], max_steps=10), BatchEnv([inst], max_steps=10)
    batched = PicoPolicy(model, cfg)
    rng = np.random.default_rng(0)
    batched.reset(env, rng)
    agents = [AgentPolicy(model, i, cfg) for i in range(6)]
    for i, a in enumerate(agents):
        a.reset(inst.starts[i], inst.goals[i])
        a.set_map(inst.grid)
    settled = 0
    for _ in range(10):
        want = batched.act(env, rng)[0]
        obs, goal = env2.observe()
        msgs = [a.encode(obs[0, i], goal[0, i], env2.pos[0, i], env2.goals[0, i])[1] for i, a in enumerate(agents)]
        for _ in range(cfg.cbrp.rounds_per_step):
            beacons = [a.beacon() for a in agents]  # roles at the start of the round
            for a in agents:
                a.elect(beacons)
        inbox = [(i, tuple(env2.pos[0, i]), m) for i, m in enumerate(msgs)]
        casts = [(a.agent_id, a.pos, a.broadcast(inbox)) for a in agents if a.is_head]
        neighbours = [(a.pos[0], a.pos[1], a.waiting) for a in agents]  # from the round-0 beacons
        got = np.array([a.decide(casts, neighbours) for a in agents])
        if cfg.settings.coordinate:  # each agent settles on the claims of the agents in its view
            claims = [a.claim() for a in agents]
            chosen = got
            got = np.array([a.settle([c for c in claims if max(abs(c[1] - a.pos[0]), abs(c[2] - a.pos[1])) <= 5])
                            for a in agents])
            settled += int((chosen != got).sum())
            assert [a.asked for a in agents] == batched.asked[0].tolist()  # make_way's flags for the next tick
            forced += sum(a.asked for a in agents)
        assert [a.state.role for a in agents] == batched.state.role[0].tolist()
        assert np.allclose([a._tick["received"] for a in agents], batched.last["received"][0], atol=1e-5)
        assert np.array_equal(got, want)
        assert [a.stuck for a in agents] == (batched.last["stuck"][0].tolist() if cfg.settings.unstick else [False] * 6)
        forced += sum(a.stuck for a in agents)
        env.step(want[None])
        env2.step(got[None])
        if cfg.settings.learn_distance:  # each agent's learned distances equal its row of the batched maps
            assert all(np.array_equal(a.dist, batched.dist[0, i]) for i, a in enumerate(agents))
    assert forced > 0 or not cfg.settings.unstick  # the rule (unstick, or make_way) did fire
    assert settled > 0 or not cfg.settings.coordinate  # some claim was turned into a stay
    if cfg.settings.learn_distance:  # and some distance was learned
        assert (batched.dist[0] > distance_maps(inst.grid, inst.goals)).any()


@pytest.mark.parametrize("cfg", [PolicyConfig(), PolicyConfig(settings=Settings(unstick=1)), PolicyConfig(settings=Settings(unstick=1, shield=True)),
                                 PolicyConfig(settings=Settings(unstick=1, coordinate=True, goal_bias=1.0, learn_distance=True))],
                         ids=["greedy", "unstick", "shield", "learn_distance"])
def test_finished_episodes_are_skipped_without_changing_the_others(exported, cfg):
    model = load_model(exported[1])
    live = random_instance(31)
    done = Instance(live.grid, live.goals, live.goals, name="solved")  # on its goals at reset
    pol = PicoPolicy(model, cfg)

    def play(instances):
        env = BatchEnv(instances, max_steps=12)
        rng = np.random.default_rng(3)
        pol.reset(env, rng)
        acts = []
        while not env.done.all():
            acts.append(pol.act(env, rng))
            env.step(acts[-1])
        return np.stack(acts), env.pos

    alone, pos_alone = play([live])
    both, pos_both = play([done, live, live])
    assert (both[:, 0] == 0).all() and pol.last["rows"].tolist() == [1, 2]
    assert np.array_equal(both[:, 1], alone[:, 0]) and np.array_equal(both[:, 2], alone[:, 0])
    assert np.array_equal(pos_both[1], pos_alone[0])


def test_mask_keeps_actions_valid(exported):
    model = load_model(exported[1])
    env = BatchEnv([random_instance(21, side=8, n=10, density=0.3)], max_steps=15)
    pol = make_planner({"model": str(exported[1]), "mask": True})
    rng = np.random.default_rng(1)
    pol.reset(env, rng)
    while not env.done.all():
        env.step(pol.act(env, rng))
    # Masked moves never hit an obstacle or the border (two agents may still pick the same free cell).
    assert env.counts["CO"][0] == 0 and env.counts["OOB"][0] == 0
    assert env.counts["TM"][0] > 0


def test_unstick_forces_the_best_valid_move_after_k_still_ticks():
    from models.policy import choose_actions, stuck_agents

    # counts: agent 0 stays put (3rd still tick), agent 1 moved, agent 2 still but on its goal
    prev = np.array([[1, 1], [2, 2], [4, 4]])
    pos = np.array([[1, 1], [2, 3], [4, 4]])
    goals = np.array([[0, 0], [0, 0], [4, 4]])
    stuck, still, wait = stuck_agents(np.array([1, 5, 7]), prev, pos, goals, after=2)
    assert stuck.tolist() == [True, False, False] and still.tolist() == [0, 0, 8]
    assert wait.tolist() == [2, 0, 0]  # waiting (yield_after): before the restart, 0 on the goal
    stuck, still, wait = stuck_agents(np.array([-1, -1, -1]), pos, pos, goals, after=1)  # first tick: 0
    assert stuck.tolist() == [False, False, False] and still.tolist() == [0, 0, 0]
    stuck, still, wait = stuck_agents(np.array([1, 5, 7]), prev, pos, goals, after=0)  # unstick off
    assert stuck.tolist() == [False, False, False] and still.tolist() == [2, 0, 8] and wait.tolist() == [2, 0, 0]
    # logits prefer stay, then east (an obstacle), then south: a stuck agent goes south
    obs = np.zeros((2, 4, 11, 11), np.float32)
    obs[:, 3, 5, 6] = 1  # obstacle east of both
    logits = torch.tensor([[5.0, 4.0, 3.0, 1.0, 0.0]] * 2)
    assert choose_actions(logits, obs, False, np.array([True, False])).tolist() == [2, 0]
    assert choose_actions(logits, obs, True, None).tolist() == [0, 0]
    walled = np.ones((1, 4, 11, 11), np.float32)  # no valid move at all: it stays
    assert choose_actions(logits[:1], walled, False, np.array([True])).tolist() == [0]


def test_unstick_is_checked():
    with pytest.raises(ValueError, match="unstick"):
        PolicyConfig(settings=Settings(unstick=-1))


def test_valid_actions_from_observation():
    obs = np.zeros((4, 11, 11), np.float32)
    obs[3, 5, 6] = 1  # obstacle east
    obs[0, 6, 5] = 1  # agent south
    obs[0, 5, 5] = 1  # itself
    assert valid_actions(obs).tolist() == [True, False, False, True, True]


def test_missing_model_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="pico export"):
        make_planner({"model": str(tmp_path / "none.pt")})


def test_pico_export_command(tmp_path):
    import argparse

    from models.commands import export as cmd

    torch.manual_seed(0)
    net = PicoNet(CFG)
    ckpt = tmp_path / "ck.pt"
    torch.save({"config": CFG.to_dict(), "model": net.state_dict(), "card": {"seed": 9}}, ckpt)
    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    out = tmp_path / "out" / "m.pt"
    assert cmd.run(p.parse_args(["--checkpoint", str(ckpt), "--out", str(out)])) == 0
    model = load_model(out)
    assert model.card["seed"] == 9 and model.card["checkpoint"] == str(ckpt)
    obs, goal, h = torch.zeros(2, 4, 11, 11), torch.zeros(2, 3), torch.zeros(2, 32)
    with torch.no_grad():
        assert torch.allclose(model.module.encode(obs, goal, h, h)[1], net.eval().encode(obs, goal, h, h)[1], atol=1e-6)
    torch.save({"model": {}}, tmp_path / "bad.pt")
    assert cmd.run(p.parse_args(["--checkpoint", str(tmp_path / "bad.pt"), "--out", str(out)])) == 1


@pytest.mark.parametrize("priority", ["learned", "heuristic"])
def test_shield_makes_the_joint_action_collision_free(exported, priority):
    """PolicyConfig.shield: the same pipeline, the joint action chosen by sim.pibt; no bumps."""
    insts = [random_instance(s, side=8, n=12, density=0.2) for s in (41, 42, 43)]
    env = BatchEnv(insts, max_steps=40)
    planner = make_planner if priority == "learned" else make_heuristic_planner
    pol = planner({"model": str(exported[1]), "preset": "paper", "shield": True, "shield_beta": 1.0, "unstick": 3})
    assert pol.cfg.settings.shield_config() == ShieldConfig(beta=1.0)
    rng = np.random.default_rng(2)
    pol.reset(env, rng)
    while not env.done.all():
        env.step(pol.act(env, rng))
    assert env.counts["CA"].sum() == 0 and env.counts["CO"].sum() == 0 and env.counts["OOB"].sum() == 0
    assert env.counts["TM"].sum() > 0
    with pytest.raises(ValueError, match="shield"):
        PolicyConfig(settings=Settings(shield=1.0))  # one type: true or false
