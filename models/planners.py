"""The learned PICO planners of `pico eval` (`pico`, `pico-heuristic`: models.policy), registered
in sim's planner registry (sim.registry). sim may not import models, so this layer registers
them; the `pico` CLI calls register() before it builds its parsers. Importing this module loads
no torch: the policy module is imported when a learned planner is made.
"""
from __future__ import annotations

from sim.registry import register_decider, register_planner


def pico(options: dict | None = None):
    """`--planner pico`: the learned priority."""
    from .policy import make_planner

    return make_planner(options)


def pico_heuristic(options: dict | None = None):
    """`--planner pico-heuristic`: the paper's ablation, p = -mh_t / mh_0."""
    from .policy import make_heuristic_planner

    return make_heuristic_planner(options)


def pico_async(options: dict | None = None):
    """`--planner pico --async`: one AgentPolicy per agent (models.async_agents)."""
    from .async_agents import make_agents

    return make_agents(options)


def register() -> None:
    register_planner("pico", pico)
    register_planner("pico-heuristic", pico_heuristic)
    register_decider("pico", pico_async)
