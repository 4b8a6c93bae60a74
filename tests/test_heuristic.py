"""The heuristic observation channels (sim.observe), the models that take them, fleet-setting
DAgger and the priority's ranking labels (issue 16)."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from models.config import NetConfig
from models.export import export, load_model
from models.network import PicoNet
from models.policy import AgentPolicy, PicoPolicy, PolicyConfig
from models.train import contested_pairs, init_weights, make_batch
from sim.actions import DELTAS
from sim.distance import distance_maps
from sim.env import BatchEnv
from sim.instance import Instance
from sim.settings import Settings
from sim.observe import crop_heuristic, heuristic_channels, heuristic_maps, observe, with_heuristic


def test_exact_small_case():
    grid = np.zeros((3, 4), dtype=bool)
    grid[1, 1] = True
    goals = np.array([[0, 0], [2, 3]])
    dist = distance_maps(grid, goals)
    maps = heuristic_maps(grid, dist, fov=3, channels=5)
    assert maps.shape == (2, 5, 5, 6)
    win = crop_heuristic(maps, np.array([[1, 0], [0, 3]]), fov=3)  # agent 0 at (1, 0), agent 1 at (0, 3)
    east, south, west, north, d = win[0]
    assert east.sum() == 0 and south.sum() == 0  # nothing east or south of a cell leads to (0, 0)
    assert west.tolist() == [[0, 0, 1], [0, 0, 0], [0, 0, 1]]  # (0,1) -> (0,0) and (2,1) -> (2,0)
    assert north.tolist() == [[0, 0, 0], [0, 1, 0], [0, 1, 0]]  # (1,0) -> (0,0), (2,0) -> (1,0)
    cap = 75.0
    np.testing.assert_allclose(d, [[1, 0, 1 / cap], [1, 1 / cap, 1], [1, 2 / cap, 3 / cap]])  # 1: off map, obstacle
    # agent 1 at (0, 3), goal (2, 3): south shortens from (0, 2), (0, 3), (1, 2), (1, 3); west nowhere
    assert win[1, 1].tolist() == [[0, 0, 0], [1, 1, 0], [1, 1, 0]]
    assert win[1, 2].sum() == 0
    assert heuristic_channels(4) == 0 and heuristic_channels(8) == 4 and heuristic_channels(9) == 5
    with pytest.raises(ValueError):
        heuristic_channels(6)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(3, 10), st.integers(1, 5), st.sampled_from([3, 5, 11]))
def test_a_move_channel_is_set_exactly_where_that_move_shortens_the_distance(seed, size, n, fov):
    rng = np.random.default_rng(seed)
    grid = rng.random((size, size)) < 0.25
    free = np.argwhere(~grid)
    if len(free) < 2 * n:
        return
    cells = free[rng.choice(len(free), 2 * n, replace=False)]
    pos, goals = cells[:n], cells[n:]
    dist = distance_maps(grid, goals)
    win = crop_heuristic(heuristic_maps(grid, dist, fov, 4), pos, fov)
    r = fov // 2
    for i in range(n):
        for a in range(1, 5):
            for u in range(fov):
                for v in range(fov):
                    x = pos[i] + (u - r, v - r)
                    y = x + DELTAS[a]
                    ok = all(0 <= c < size for c in (*x, *y)) and dist[i][tuple(x)] > 0 \
                        and dist[i][tuple(y)] == dist[i][tuple(x)] - 1
                    assert win[i, a - 1, u, v] == ok


def _random_model(tmp_path, channels):
    torch.manual_seed(0)
    net = PicoNet(NetConfig(in_channels=channels, conv_channels=(8, 8), goal_hidden=4, hidden=16, message=8,
                            received_hidden=8))
    path = tmp_path / f"m{channels}.pt"
    export(net.eval(), path, {})
    return path


FLEET = PolicyConfig(settings=Settings(coordinate=True, unstick=3, yield_after=2, goal_bias=0.5, make_way=True,
                                       learn_distance=True))


def test_agent_policy_observes_what_the_batched_policy_observes(tmp_path):
    """The ROS agent appends the channels from its own map and goal: the same inputs, so the same
    encode outputs as PicoPolicy, and the same actions on a short episode."""
    model = load_model(_random_model(tmp_path, 9))
    rng = np.random.default_rng(3)
    grid = rng.random((8, 8)) < 0.2
    free = np.argwhere(~grid)
    cells = free[rng.choice(len(free), 8, replace=False)]
    inst = Instance(grid, cells[:4], cells[4:])
    env = BatchEnv([inst], max_steps=12)
    batched = PicoPolicy(model, PolicyConfig())
    batched.reset(env, rng)
    agents = [AgentPolicy(model, i) for i in range(4)]
    for i, a in enumerate(agents):
        a.reset(inst.starts[i], inst.goals[i])
        a.set_map(grid)
    obs, gv = env.observe()
    full = with_heuristic(obs, batched.heur, env.pos, env.fov)
    assert full.shape[2] == 9
    for i, a in enumerate(agents):
        np.testing.assert_array_equal(a.observation(obs[0, i], env.pos[0, i]), full[0, i])
    no_map = AgentPolicy(model, 0)
    no_map.reset(inst.starts[0], inst.goals[0])
    assert no_map.observation(obs[0, 0], env.pos[0, 0])[4:].sum() == 0  # map unknown: zeros


def test_policy_with_heuristic_model_runs_the_fleet_setting(tmp_path):
    model = _random_model(tmp_path, 8)
    rng = np.random.default_rng(1)
    grid = np.zeros((6, 6), bool)
    inst = Instance(grid, np.array([[0, 0], [5, 5]]), np.array([[5, 5], [0, 0]]))
    env = BatchEnv([inst, inst], max_steps=40)
    pol = PicoPolicy(str(model), FLEET)
    pol.reset(env, rng)
    while not env.done.all():
        ev = env.step(pol.act(env, rng))
        assert (ev <= 1).all()  # coordinate: no collision
    assert pol.heur.shape == (2, 2, 4, 16, 16)


def test_init_widens_the_first_conv_and_keeps_the_function(tmp_path):
    """--init from a 4-channel model file: the 9-channel network starts as exactly that network."""
    path = _random_model(tmp_path, 4)
    old = load_model(path)
    cfg9 = NetConfig.from_dict({**old.config.to_dict(), "in_channels": 9})
    model, _ = init_weights(path, cfg9)
    net = PicoNet(cfg9)
    net.load_state_dict(model)
    net.eval()
    rng = np.random.default_rng(0)
    obs = torch.from_numpy((rng.random((5, 9, 11, 11)) < 0.3).astype(np.float32))
    gv = torch.from_numpy(rng.random((5, 3)).astype(np.float32))
    h = torch.zeros(5, 16)
    with torch.no_grad():
        a = net.encode(obs, gv, h, h)
        b = old.module.encode(obs[:, :4].contiguous(), gv, h, h)
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y)
    with pytest.raises(ValueError, match="another network config"):
        init_weights(path, NetConfig(in_channels=9))


def test_contested_pairs_exact():
    """Two agents whose shortest paths both lead into (0, 1); the expert moves agent 0 in and keeps
    agent 1 out, so 0 should outrank 1; agent 2 wants elsewhere and is in no pair."""
    grid = np.zeros((3, 3), bool)
    goals = np.array([[0, 2], [0, 1], [2, 2]])
    dist = distance_maps(grid, goals)
    pos = np.array([[[0, 0], [1, 1], [2, 0]]])
    action = np.array([[1, 0, 1]])  # 0 east into (0, 1); 1 stays; 2 east
    pairs = contested_pairs(dist, pos, action)
    assert pairs[0].astype(int).tolist() == [[0, 1, 0], [0, 0, 0], [0, 0, 0]]
    # unlabelled steps (-1) take part in no pair
    assert not contested_pairs(dist, pos, np.array([[1, -1, 1]])).any()


def test_make_batch_with_heuristic_channels_and_rank_pairs():
    grid = np.zeros((3, 3), bool)
    goals = np.array([[0, 2], [0, 1]], np.int16)
    from models.dataset import label_episode
    e = label_episode(grid, goals, np.array([[[0, 0], [1, 1]], [[0, 1], [1, 1]], [[0, 2], [0, 1]]]),
                      np.array([[1, 0], [1, 4]]))
    b = make_batch([e], in_channels=9)
    assert b.obs.shape == (2, 1, 2, 9, 11, 11)
    o, _ = observe(grid[None], e.pos[:1].astype(np.int64), goals[None].astype(np.int64))
    np.testing.assert_array_equal(b.obs[0, 0, :, :4].numpy(), o[0])
    assert b.rank[0, 0].tolist() == [[0, 1], [0, 0]] and b.rank[1].sum() == 0


def test_fleet_episode_labels_every_state_the_fleet_reaches(tmp_path):
    from models.dagger import fleet_episode
    from models.datagen import fleet_config
    from models.dataset import SampleConfig

    small = SampleConfig(sides=((8, 1.0),), agents=((6, 1.0),), max_density=0.2, conflicts="id_order")
    pol = PicoPolicy(str(_random_model(tmp_path, 9)), fleet_config(1.0))
    e = fleet_episode(pol, small, np.random.default_rng(4), max_policy_steps=20)
    assert e.length == len(e.pos) - 1 and (e.action >= 0).all()
    again = fleet_episode(pol, small, np.random.default_rng(4), max_policy_steps=20)
    np.testing.assert_array_equal(again.pos, e.pos)
    np.testing.assert_array_equal(again.action, e.action)


def test_plan_labels_lookahead_labels_the_next_planned_move_and_keeps_the_first_for_priority():
    from models.dagger import plan_labels

    grid = np.zeros((3, 4), bool)
    goals = np.array([[0, 3], [2, 0], [1, 1]])
    pos = np.array([[0, 0], [2, 1], [1, 1]])
    # agent 0 waits two steps then goes east; agent 1 goes west now; agent 2 sits on its goal, later steps aside north
    paths = np.array([[[0, 0], [0, 0], [0, 0], [0, 1]],
                      [[2, 1], [2, 0], [2, 0], [2, 0]],
                      [[1, 1], [1, 1], [1, 1], [0, 1]]])
    ahead, first = plan_labels(grid, pos, goals, paths, "lookahead")
    assert first.tolist() == [0, 3, 0]
    assert ahead.tolist() == [1, 3, 0]  # east for the waiting agent; the agent on its goal keeps its stay
    intent, first2 = plan_labels(grid, pos, goals, paths, "intent")
    assert intent.tolist() == [0, 3, 0] and first2.tolist() == [0, 3, 0]


def test_fleet_episode_with_lacam_fallback_and_lookahead_labels(tmp_path):
    from models.dagger import fleet_episode
    from models.datagen import fleet_config
    from models.dataset import SampleConfig

    # a 0 s ODrM* budget cannot plan 12 agents, so LaCAM labels every state
    small = SampleConfig(sides=((8, 1.0),), agents=((12, 1.0),), max_density=0.2, conflicts="id_order",
                         labels="lookahead", fallback="lacam", time_limit=1e-6)
    pol = PicoPolicy(str(_random_model(tmp_path, 4)), fleet_config(3.0))
    e = fleet_episode(pol, small, np.random.default_rng(5), max_policy_steps=12)
    assert e.replans == e.length > 0  # every state labelled by the fallback
    off_goal = ~(e.pos[:-1] == e.goals[None]).all(-1)
    assert (e.action[off_goal] > 0).mean() > 0.9  # lookahead: off-goal agents are told where to go, not to wait


def test_train_only_the_priority_head_leaves_every_other_weight_unchanged(tmp_path):
    from models.dagger import fleet_episode
    from models.datagen import fleet_config
    from models.dataset import SampleConfig
    from models.train import TrainConfig, train

    path = _random_model(tmp_path, 4)
    small = SampleConfig(sides=((8, 1.0),), agents=((6, 1.0),), max_density=0.2, conflicts="id_order")
    pol = PicoPolicy(str(path), fleet_config(1.0))
    eps = [fleet_episode(pol, small, np.random.default_rng(k), max_policy_steps=20) for k in range(8)]
    net_cfg = load_model(path).config
    cfg = TrainConfig(net=net_cfg, train_only=("priority_head",), iterations=3, agents_per_batch=12,
                      val_fraction=0.2, lr=1e-2, threads=1)
    train(None, tmp_path / "run", cfg, progress=False, episodes=eps, init=path)
    before = PicoNet(net_cfg)
    before.load_state_dict(init_weights(path, net_cfg)[0])
    after = torch.load(tmp_path / "run" / "checkpoint.pt", map_location="cpu", weights_only=False)["model"]
    changed = {k.split(".")[0] for k, v in before.state_dict().items() if not torch.equal(v, after[k])}
    assert changed == {"priority_head"}
    with pytest.raises(ValueError, match="no module"):
        train(None, tmp_path / "run2", TrainConfig(net=net_cfg, train_only=("nope",), iterations=1),
              progress=False, episodes=eps)
