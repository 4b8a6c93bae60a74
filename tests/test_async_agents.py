"""The PICO agents of the asynchronous world (models/async_agents.py) run the one policy pipeline:
agents out of each other's view decide exactly as the batched PicoPolicy does, tick after tick."""
import numpy as np
import pytest
import torch

from models.async_agents import make_agents
from models.policy import make_planner
from sim.env import BatchEnv
from sim.instance import Instance

torch.set_num_threads(1)


@pytest.mark.parametrize("preset", ["paper", "fleet"])
def test_agents_out_of_view_decide_as_pico_eval(preset):
    grid = np.zeros((30, 30), bool)
    grid[5:25, 14] = True  # a wall, so the goal vectors and the distance maps matter
    starts, goals = np.array([[2, 2], [27, 27], [2, 27]]), np.array([[20, 25], [3, 4], [26, 3]])
    inst = Instance(grid, starts, goals)
    env = BatchEnv([inst], max_steps=8)
    batched = make_planner({"preset": preset})
    batched.reset(env, np.random.default_rng(0))
    agents = make_agents({"preset": preset})
    agents.reset(grid, starts, goals, np.random.default_rng(0))
    for _ in range(8):  # they stay > 11 cells apart: nobody is in anyone's view
        want = batched.act(env, np.random.default_rng(0))[0]
        got = [agents.decide(i, tuple(env.pos[0, i]), tuple(goals[i]), [])[0] for i in range(3)]
        for i in range(3):
            agents.settled(i, got[i], [])
        assert got == want.tolist()
        env.step(want[None])
    assert (env.pos[0] != starts).any()


def test_a_new_goal_is_followed_as_pico_eval_follows_it():
    """Lifelong: halfway, every agent gets a new goal; the asynchronous agents (which see it in
    decide's goal) keep deciding as the batched PicoPolicy does when env.goals change."""
    grid = np.zeros((30, 30), bool)
    grid[5:25, 14] = True
    starts, goals = np.array([[2, 2], [27, 27], [2, 27]]), np.array([[20, 25], [3, 4], [26, 3]])
    env = BatchEnv([Instance(grid, starts, goals)], max_steps=12)
    batched = make_planner({"preset": "fleet"})
    batched.reset(env, np.random.default_rng(0))
    agents = make_agents({"preset": "fleet"})
    agents.reset(grid, starts, goals, np.random.default_rng(0))
    for t in range(12):
        if t == 5:
            env.goals[0] = np.array([[8, 2], [27, 20], [10, 27]])
        want = batched.act(env, np.random.default_rng(0))[0]
        got = [agents.decide(i, tuple(env.pos[0, i]), tuple(env.goals[0, i]), [])[0] for i in range(3)]
        for i in range(3):
            agents.settled(i, got[i], [])
        assert got == want.tolist(), t
        env.step(want[None])
