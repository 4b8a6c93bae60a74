"""The planners `pico eval` knows by name: name -> factory(options dict) -> planner (sim.planners
says what a planner is). The built-in ones are registered here; the learned PICO planners live
in models, which sim may not import, so the layer above registers them (models.planners.register,
called by the `pico` CLI before it builds its parsers).
"""
from __future__ import annotations

from typing import Callable

from . import lacam, odrmstar, pibt
from .async_exec import RandomDecider
from .planners import GreedyPolicy, RandomPolicy

_REGISTRY: dict[str, Callable] = {
    "random": RandomPolicy,
    "greedy": GreedyPolicy,
    "pibt": pibt.PibtPolicy,
    "odrmstar": odrmstar.make_planner,
    "lacam": lacam.make_planner,
}


def register_planner(name: str, factory: Callable) -> None:
    """Add (or replace) a planner: factory(options dict) -> a policy or plan-then-execute planner."""
    if not callable(factory):
        raise TypeError(f"planner {name!r}: the factory must be callable, got {factory!r}")
    _REGISTRY[name] = factory


def planner_names() -> list[str]:
    return list(_REGISTRY)


def make_planner(name: str, options: dict | None = None):
    if name not in _REGISTRY:
        raise ValueError(f"unknown planner {name!r}; choose from {planner_names()}")
    return _REGISTRY[name](dict(options or {}))


# The deciders of asynchronous execution (`pico eval --async`, sim.async_exec.Decider): name ->
# factory(options dict) -> a Decider. The learned one is registered by models.planners too.
_ASYNC: dict[str, Callable] = {"random": lambda options: RandomDecider()}


def register_decider(name: str, factory: Callable) -> None:
    if not callable(factory):
        raise TypeError(f"decider {name!r}: the factory must be callable, got {factory!r}")
    _ASYNC[name] = factory


def make_decider(name: str, options: dict | None = None):
    if name not in _ASYNC:
        raise ValueError(f"planner {name!r} has no asynchronous form; with --async choose from {sorted(_ASYNC)}")
    return _ASYNC[name](dict(options or {}))
