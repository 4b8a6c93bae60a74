"""Imitation data: labels with exact values, expert rollouts under the pico rules, shards."""
import numpy as np
import pytest

from models.datagen import DataGenConfig, generate_dataset
from models.dataset import SampleConfig, expert_episode, label_episode, load_dir, sample_instance
from models.labels import blocking_labels, on_goal_labels, priority_labels
from sim.distance import distance_maps
from sim.rules import step

SMALL = SampleConfig(sides=((10, 1.0),), agents=((3, 0.5), (6, 0.5)), max_density=0.2)


def test_priority_labels_exact():
    grid = np.zeros((3, 4), bool)
    grid[1, 1] = True
    goals = np.array([[0, 3], [2, 0]])
    dist = distance_maps(grid, goals)
    # agent 0 at (0,0): east is on a shortest path, south is not; agent 1 stays off / on its goal.
    pos = np.array([[[0, 0], [2, 1]], [[0, 0], [2, 0]], [[0, 0], [2, 0]]])
    act = np.array([[1, 0], [2, 0], [0, 3]])
    got = priority_labels(dist, pos, act, goals)
    np.testing.assert_array_equal(got, [[1, 0], [0, 1], [0, 0]])


def test_blocking_labels_corridor():
    # A 1-wide corridor: agent 0 sits on its goal in the middle, agent 1 must get past it.
    grid = np.ones((3, 7), bool)
    grid[1, :] = False
    goals = np.array([[1, 3], [1, 6]])
    pos = np.array([[[1, 3], [1, 1]], [[1, 2], [1, 1]]])  # t=1: agent 0 is off its goal
    got = blocking_labels(grid, pos, goals)
    np.testing.assert_array_equal(got, [[1, 0], [0, 0]])
    # With a detour of 2 steps (< 10) around the goal there is no blocking.
    grid2 = np.zeros((3, 7), bool)
    np.testing.assert_array_equal(blocking_labels(grid2, pos, goals), [[0, 0], [0, 0]])
    np.testing.assert_array_equal(on_goal_labels(pos, goals), [[1, 0], [0, 0]])


def test_expert_episode_replays_under_pico_rules():
    e = expert_episode(SMALL, np.random.default_rng([7, 0]))
    t, n = e.action.shape
    assert e.pos.shape == (t + 1, n, 2) and e.success
    pos = e.pos[0].astype(np.int64)[None]
    for k in range(t):  # the stored actions reproduce the stored positions, without any collision
        pos, ev = step(e.grid[None], pos, e.action[k][None].astype(np.int64), "pico")
        assert (ev[0] <= 1).all()
        np.testing.assert_array_equal(pos[0], e.pos[k + 1])
    assert (e.pos[-1] == e.goals).all()
    again = label_episode(e.grid, e.goals, e.pos, e.action)
    np.testing.assert_array_equal(again.priority, e.priority)


def test_sample_instance_mix_caps_agents():
    cfg = SampleConfig(sides=((4, 1.0),), agents=((64, 1.0),), max_density=0.0)
    inst = sample_instance(cfg, np.random.default_rng(0))
    assert inst.n_agents == 4  # 16 free cells / 4 per agent


def test_datagen_shards_resume_and_determinism(tmp_path):
    cfg = DataGenConfig(episodes=3, seed=5, shard_size=2, workers=1, sample=SMALL)
    meta = generate_dataset(tmp_path / "a", cfg, progress=False)
    assert sorted(p.name for p in (tmp_path / "a").glob("shard_*.npz")) == ["shard_00000.npz", "shard_00001.npz"]
    eps = load_dir(tmp_path / "a")
    assert len(eps) == 3 and meta["new_samples"] == sum(e.length * e.n_agents for e in eps)
    (tmp_path / "a" / "shard_00001.npz").unlink()  # resume writes only the missing shard
    again = generate_dataset(tmp_path / "a", cfg, progress=False)
    assert again["new_samples"] == eps[2].length * eps[2].n_agents
    other = load_dir(tmp_path / "a")
    for x, y in zip(eps, other):
        np.testing.assert_array_equal(x.pos, y.pos)
        np.testing.assert_array_equal(x.blocking, y.blocking)
    with pytest.raises(ValueError, match="another config"):
        generate_dataset(tmp_path / "a", DataGenConfig(episodes=3, seed=6, shard_size=2, workers=1,
                                                       sample=SMALL), progress=False)


def test_load_dir_empty(tmp_path):
    with pytest.raises(FileNotFoundError, match="pico datagen"):
        load_dir(tmp_path)


@pytest.mark.parametrize("labels,want", [("intent", [1, 1]), ("effect", [0, 1])])
def test_blocked_follow_is_labelled_by_intent_or_effect(labels, want):
    """Agent 0 follows agent 1 along a corridor: under the id-order pico rules agent 0 moves first
    and is blocked by agent 1, which has not moved yet. "intent" labels the planned move (east),
    "effect" labels what it did (stay); the positions replay exactly under the pico rules either way."""
    from models.dataset import expert_rollout
    from sim.instance import Instance

    grid = np.ones((3, 5), bool)
    grid[1, :] = False
    inst = Instance(grid, np.array([[1, 0], [1, 1]]), np.array([[1, 2], [1, 3]]))
    cfg = SampleConfig(labels=labels, conflicts="no_rotation")
    pos, acts, ok, _ = expert_rollout(inst, cfg, np.random.default_rng(0))
    assert ok
    np.testing.assert_array_equal(acts[0], want)
    np.testing.assert_array_equal(pos[1], [[1, 0], [1, 2]])  # agent 0 stayed, agent 1 moved
    for t in range(len(acts)):
        nxt, _ = step(grid[None], pos[t][None].astype(np.int64), acts[t][None].astype(np.int64), "pico")
        np.testing.assert_array_equal(nxt[0], pos[t + 1])


def test_sample_config_rejects_unknown_labels():
    with pytest.raises(ValueError, match="labels"):
        SampleConfig(labels="guess")


def test_sample_instance_warehouse_draws_floors_and_caps_agents():
    from sim.generate import draw_warehouse

    cfg = SampleConfig(preset="warehouse", sides=((12, 1.0),), agents=((500, 1.0),), min_free_per_agent=2)
    inst = sample_instance(cfg, np.random.default_rng(3))
    assert inst.name.startswith("warehouse-12x") and inst.meta["layout"] == "warehouse"
    assert inst.n_agents == int((~inst.grid).sum()) // 2  # capped at the free cells / 2
    rng = np.random.default_rng(3)
    rng.choice(1, p=[1.0]), rng.choice(1, p=[1.0])  # the side's and the count's draws come first
    same = draw_warehouse(12, 500, rng, 2)
    assert same.name == inst.name and (same.starts == inst.starts).all()


def test_sample_config_rejects_unknown_rules_and_caps():
    with pytest.raises(ValueError, match="rules must be one of"):
        SampleConfig(rules="teleport")
    with pytest.raises(ValueError, match="min_free_per_agent"):
        SampleConfig(min_free_per_agent=0)
    with pytest.raises(ValueError, match="'warehouse'"):
        SampleConfig(preset="hangar")


def test_old_data_folders_resume_with_the_new_sample_fields(tmp_path):
    import dataclasses
    import json

    cfg = DataGenConfig(episodes=1, seed=5, shard_size=1, workers=1, sample=SMALL)
    generate_dataset(tmp_path / "a", cfg, progress=False)
    meta = json.loads((tmp_path / "a" / "datagen.json").read_text())
    for k in ("rules", "min_free_per_agent"):  # a folder written before these fields existed
        meta["sample"].pop(k, None)
    (tmp_path / "a" / "datagen.json").write_text(json.dumps(meta))
    assert generate_dataset(tmp_path / "a", cfg, progress=False)["new_samples"] == 0
    with pytest.raises(ValueError, match="another config"):
        generate_dataset(tmp_path / "a", dataclasses.replace(cfg, sample=dataclasses.replace(SMALL, rules="simultaneous")),
                         progress=False)
