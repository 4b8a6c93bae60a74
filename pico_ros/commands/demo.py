"""`pico demo`: the README's run command (`make demo`): the main job, `pico run` on its default
instance (a 20x20 benchmark instance, 16 agents, 2 agent processes, the shipped model) with its
default settings, the `fleet` preset (sim/settings.py: local coordination and its rules), so the
fleet runs without collisions and without a central node."""
from __future__ import annotations

HELP = "the main job on the shipped default model (what `make demo` runs): `pico run` with the fleet preset"


def add_arguments(p):
    pass


def run(args) -> int:
    import argparse

    from pico_ros.commands import run as run_command

    p = argparse.ArgumentParser(prog="pico run")
    run_command.add_arguments(p)
    return run_command.run(p.parse_args(["--preset", "fleet"]))
