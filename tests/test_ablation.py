"""models.ablation through the policy pipeline, and `pico ablate` on a tiny budget."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from models.ablation import ABLATIONS, DRAWS, TIE_SCALE, Ablation, agent_generators, distance_scores
from models.config import NetConfig
from models.export import export, load_model
from models.network import PicoNet
from models.policy import AgentPolicy, PicoPolicy, PolicyConfig, choose_many, reset_draws, settle_many
from sim.distance import next_cell_distance
from sim.env import BatchEnv
from sim.instance import Instance
from sim.settings import Settings, SettingsError

CFG = NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)
FLEET = Settings(unstick=3, yield_after=1, coordinate=True, goal_bias=1.0, make_way=True, learn_distance=True)


def config(mode: str, settings: Settings = FLEET) -> PolicyConfig:
    return PolicyConfig(settings=dataclasses.replace(settings, ablation=mode))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    torch.manual_seed(3)
    path = tmp_path_factory.mktemp("m") / "tiny.pt"
    export(PicoNet(CFG).eval(), path, {"seed": 3, "data": "none (random init)"})
    return load_model(path)


def random_instance(seed, side=10, n=6, density=0.15):
    rng = np.random.default_rng(seed)
    grid = rng.random((side, side)) < density
    free = np.argwhere(~grid)
    cells = free[rng.permutation(len(free))[: 2 * n]]
    return Instance(grid, cells[:n], cells[n:], name=f"rand{seed}")


def test_what_each_mode_uses():
    table = {m: (Ablation(m).learned_priority, Ablation(m).network_moves, Ablation(m).messages,
                 Ablation(m).uses_network, Ablation(m).random) for m in ABLATIONS}
    assert table == {"full": (True, True, True, True, False),
                     "no_messages": (True, True, False, True, False),
                     "random_priority": (False, True, True, True, True),
                     "no_network": (False, False, False, False, True),
                     "distance_moves": (True, False, False, True, True)}
    with pytest.raises(ValueError, match="ablation must be one of"):
        Ablation("no_rules")
    with pytest.raises(SettingsError, match="ablation must be one of"):
        Settings(ablation="no_rules")


def test_shield_takes_no_ablation():
    with pytest.raises(SettingsError, match="not the collision shield"):
        Settings(shield=True, ablation="no_network")
    assert Settings(shield=True).ablation == "full"


def test_distance_scores_rank_distance_first_then_the_key():
    nd = np.array([[3, 2, 2, 1e6, 4]])
    keys = np.array([[0.9, 0.1, 0.8, 0.99, 0.0]])
    s = distance_scores(nd, keys)
    assert np.allclose(s, [[-3 + 0.45, -2 + 0.05, -2 + 0.4, -1e6 + 0.495, -4]])
    assert s.argmax() == 2 and TIE_SCALE < 1  # the shorter distance always wins; the key breaks ties


class Forbidden:
    """A module whose network must not run."""

    def encode(self, *a):
        raise AssertionError("the network was called")

    act = encode


def test_no_network_never_calls_the_network(model):
    blind = type(model)(Forbidden(), model.config, model.card, model.path)
    inst = random_instance(2)
    env = BatchEnv([inst, random_instance(3)], max_steps=30)
    pol = PicoPolicy(blind, config("no_network"))
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    while not env.done.all():
        env.step(pol.act(env, rng))
    assert env.records()[0]["CA"] == 0 and (pol.last["logits"] == 0).all() and (pol.last["message"] == 0).all()
    agent = AgentPolicy(blind, 0, config("no_network"))
    agent.reset(inst.starts[0], inst.goals[0], rng=np.random.default_rng(1))
    agent.set_map(inst.grid)
    obs, goal = BatchEnv([inst]).observe()
    agent.encode(obs[0, 0], goal[0, 0], inst.starts[0], inst.goals[0])
    agent.elect([agent.beacon()])
    assert 0 <= agent.decide([]) < 5


def test_no_messages_zeroes_what_the_agents_receive(model):
    env = BatchEnv([random_instance(4)], max_steps=8)
    got = {}
    for mode in ("full", "no_messages"):
        pol = PicoPolicy(model, config(mode, Settings()))
        rng = np.random.default_rng(0)
        pol.reset(env, rng)
        obs, goal = env.observe()
        pol.act(env, rng)
        got[mode] = pol.last
    assert np.abs(got["full"]["received"]).max() > 0  # (so the test can fail)
    assert (got["no_messages"]["received"] == 0).all()
    assert np.array_equal(got["full"]["priority"], got["no_messages"]["priority"])
    with torch.inference_mode():
        feats = model.module.encode(torch.from_numpy(obs[0]), torch.from_numpy(goal[0]),
                                    torch.zeros(6, 32), torch.zeros(6, 32))[0]
        want = model.module.act(feats, torch.zeros(6, 8)).numpy()
    assert np.allclose(got["no_messages"]["logits"][0], want, atol=1e-6)


def test_priority_noise_adds_sigma_times_each_agents_first_draw(model):
    env = BatchEnv([random_instance(5)], max_steps=4)
    plain, noisy = PicoPolicy(model, config("full")), PicoPolicy(model, config("full", dataclasses.replace(
        FLEET, priority_noise=3.0)))
    plain.reset(env, np.random.default_rng(7))
    noisy.reset(env, np.random.default_rng(7))
    mirror = agent_generators(np.random.default_rng(7), (1, 6))
    for _ in range(3):
        plain.act(env, np.random.default_rng(0))
        a = noisy.act(env, np.random.default_rng(0))
        want = plain.last["priority"] + 3.0 * np.array([[g.random(DRAWS)[0] for g in row] for row in mirror])
        assert np.allclose(noisy.last["priority"], want, atol=1e-12)
        env.step(a)
    with pytest.raises(SettingsError, match="priority_noise is for the learned priority"):
        dataclasses.replace(FLEET, priority_noise=1.0, ablation="no_network")
    with pytest.raises(SettingsError, match="priority_noise must be a finite float >= 0"):
        dataclasses.replace(FLEET, priority_noise=-1.0)


def test_random_priority_is_each_agents_first_draw_every_tick(model):
    env = BatchEnv([random_instance(5), random_instance(6)], max_steps=5)
    pol = PicoPolicy(model, config("random_priority"))
    rng = np.random.default_rng(7)
    pol.reset(env, rng)
    mirror = agent_generators(np.random.default_rng(7), (2, 6))
    seen = []
    while not env.done.all():
        env.step(pol.act(env, rng))
        want = np.array([[g.random(DRAWS)[0] for g in row] for row in mirror])
        assert np.array_equal(pol.last["priority"], want)
        seen.append(want)
    assert len(seen) == 5 and not np.array_equal(seen[0], seen[1])


@pytest.mark.parametrize("mode", ["no_network", "distance_moves"])
def test_distance_ranked_moves_take_a_shortest_step(model, mode):
    """Without coordination or forced moves every agent takes a move of least distance to go,
    the tie broken by its draw; distance_moves keeps the network's priority."""
    inst = random_instance(8, side=12, n=5, density=0.1)
    env = BatchEnv([inst], max_steps=6)
    pol = PicoPolicy(model, config(mode, Settings()))
    ref = PicoPolicy(model, config("full", Settings()))
    rng = np.random.default_rng(1)
    pol.reset(env, rng)
    ref.reset(env, np.random.default_rng(1))
    mirror = agent_generators(np.random.default_rng(1), (1, 5))
    ties = 0
    while not env.done.all():
        nd = next_cell_distance(pol.dist, env.pos)[0]
        a = pol.act(env, rng)
        ref.act(env, rng)
        keys = np.array([g.random(DRAWS)[1:] for g in mirror[0]])
        best = nd == nd.min(-1, keepdims=True)
        assert best[np.arange(5), a[0]].all()
        assert np.array_equal(a[0], (-nd + TIE_SCALE * keys).argmax(-1))
        ties += int((best.sum(-1) > 1).sum())
        if mode == "distance_moves":
            assert np.array_equal(pol.last["priority"], ref.last["priority"])
        env.step(a)
    assert ties > 0  # some tie was broken by the draw


def agents_tick(agents, env, push=False, together=False):
    """One tick of AgentPolicy agents as decentralised agents run it (every message delivered),
    on the one episode of `env` -> (the actions taken, how many claims push changed). together:
    the choices and the settling made for all agents at once (choose_many, settle_many), as one
    agent process makes them for its agents."""
    obs, goal = env.observe()
    msgs = [a.encode(obs[0, i], goal[0, i], env.pos[0, i], env.goals[0, i])[1] for i, a in enumerate(agents)]
    beacons = [a.beacon() for a in agents]
    for a in agents:
        a.elect(beacons)
    inbox = [(i, tuple(env.pos[0, i]), m) for i, m in enumerate(msgs)]
    casts = [(a.agent_id, a.pos, a.broadcast(inbox)) for a in agents if a.is_head]
    neighbours = [(a.pos[0], a.pos[1], a.waiting) for a in agents]
    if together:
        logits = []
        for a in agents:
            a.receive(casts)
            feats, received = a.act_inputs()
            with torch.inference_mode():
                logits.append(a.model.module.act(feats, torch.from_numpy(received[None])))
        greedy = choose_many(agents, logits, [neighbours] * len(agents))
    else:
        greedy = [a.decide(casts, neighbours) for a in agents]
    pushed = 0
    if push:
        pushes = [a.push_claim() for a in agents]
        pushed = sum(a.plan(pushes) != g for a, g in zip(agents, greedy))
    claims = [a.claim() for a in agents]
    views = [[c for c in claims if max(abs(c[1] - a.pos[0]), abs(c[2] - a.pos[1])) <= 5] for a in agents]
    if together:
        got = np.array(settle_many(agents, views))
    else:
        got = np.array([a.settle(v) for a, v in zip(agents, views)])
    return got, pushed


@pytest.mark.parametrize("together", [False, True])
@pytest.mark.parametrize("mode,noise", [(m, 0.0) for m in ABLATIONS if m != "full"] + [("full", 2.0),
                                                                                       ("distance_moves", 0.5)])
def test_per_agent_equals_batched(model, mode, noise, together):
    """Each mode, one agent at a time (AgentPolicy, as a ROS agent runs it) == the batched policy,
    under the fleet's rules; each agent with its own Generator, seeded by the seed reset_draws
    gives it (what `pico run --lifelong` hands its agents). together: the agents choose and settle
    in one choose_many / settle_many (as an agent process does). noise: Settings.priority_noise
    over the learned priority."""
    n = 6
    inst = random_instance(11, n=n)
    env, env2 = BatchEnv([inst], max_steps=12), BatchEnv([inst], max_steps=12)
    cfg = config(mode, dataclasses.replace(FLEET, priority_noise=noise))
    batched = PicoPolicy(model, cfg)
    rng = np.random.default_rng(0)
    batched.reset(env, rng)
    _, seeds = reset_draws(cfg, np.random.default_rng(0), 1, n)
    gens = [None] * n if seeds is None else [np.random.default_rng(int(s)) for s in seeds[0]]
    assert (seeds is None) == (mode in ("full", "no_messages") and not noise)
    agents = [AgentPolicy(model, i, cfg) for i in range(n)]
    for i, a in enumerate(agents):
        a.reset(inst.starts[i], inst.goals[i], rng=gens[i])
        a.set_map(inst.grid)
    for _ in range(12):
        want = batched.act(env, rng)[0]
        got, _ = agents_tick(agents, env2, together=together)
        assert [a._tick["priority"] for a in agents] == pytest.approx(batched.last["priority"][0].tolist(), abs=1e-6)
        assert np.allclose([a._tick["received"] for a in agents], batched.last["received"][0], atol=1e-5)
        assert np.array_equal(got, want)
        env.step(want[None])
        env2.step(got[None])


def test_pico_ablate_smoke(model, tmp_path, capsys):
    from pico_ros.cli import main

    suite = tmp_path / "suite"
    assert main(["gen", "--out", str(suite), "--size", "8", "--agents", "3", "--density", "0", "0.1",
                 "--count", "2", "--seed", "1"]) == 0
    out = tmp_path / "ablate.json"
    assert main(["ablate", "--suite", str(suite), "--model", model.path, "--max-steps", "20", "--quiet",
                 "--json", str(out), "--card"]) == 0
    text = capsys.readouterr().out
    card = load_model(model.path).card["ablation"]
    assert card["command"] == (f"pico ablate --suite {suite} --model {model.path} --max-steps 20 --preset fleet")
    assert card["model_sha256"] == __import__("hashlib").sha256(open(model.path, "rb").read()).hexdigest()
    assert list(card["modes"]) == list(ABLATIONS) and card["verdict"].startswith("full - no_network:")
    data = json.loads(out.read_text())
    assert list(data) == list(ABLATIONS)
    for mode, res in data.items():
        assert res["planner"] == "pico" and res["options"]["ablation"] == mode and res["options"]["preset"] == "fleet"
        assert [(c["agents"], c["density"], c["episodes"]) for c in res["cells"]] == [(3, 0.0, 2), (3, 0.1, 2)]
    assert "sum (MS mean)" in text and "full - no_network:" in text
    # the same JSON as `pico eval --json` with the fleet flags and --ablation
    one = tmp_path / "eval.json"
    assert main(["eval", "--planner", "pico", "--suite", str(suite), "--model", model.path, "--max-steps", "20",
                 "--quiet", "--coordinate", "--unstick", "10", "--yield", "5", "--goal-bias", "3", "--make-way",
                 "--learn-distance", "--ablation", "no_network", "--json", str(one)]) == 0
    ev = json.loads(one.read_text())
    assert [c["records"] for c in ev["cells"]] == [c["records"] for c in data["no_network"]["cells"]]
    assert main(["eval", "--planner", "pico", "--suite", str(suite), "--model", model.path, "--quiet",
                 "--ablation", "nothing"]) == 1
    assert "ablation must be one of" in capsys.readouterr().err
    assert main(["ablate", "--suite", str(suite), "--ablation", "full"]) == 1
    assert "--modes" in capsys.readouterr().err
