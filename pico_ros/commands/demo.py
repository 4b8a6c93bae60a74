"""`pico demo`: the README's run command (`make demo`): the main job, `pico run` on its default
instance (a 20x20 benchmark instance, 16 agents, 2 agent processes, the shipped model), with the
recommended decentralised setting (pico_ros.commands.run.COORDINATED: local coordination and its
rules, README "Local coordination"), so the fleet runs without collisions and without a central node."""
from __future__ import annotations

HELP = "the main job on the shipped default model (what `make demo` runs): `pico run` with local coordination"


def add_arguments(p):
    pass


def run(args) -> int:
    from pico_ros.cli import main
    from pico_ros.commands.run import coordinated_flags

    return main(["run", *coordinated_flags()])
