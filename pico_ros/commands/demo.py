"""`pico demo`: the README's run command (`make demo`): the main job, `pico run`, with its
defaults (a 20x20 benchmark instance, 16 agents, 2 agent processes, the shipped model)."""
from __future__ import annotations

HELP = "the main job on the shipped default model (what `make demo` runs): `pico run` defaults"


def add_arguments(p):
    pass


def run(args) -> int:
    from pico_ros.cli import main

    return main(["run"])
