"""`pico <command> ...`: one console command; each subcommand lives in its own module.

A command module exposes `HELP` (one line), `add_arguments(parser)` and `run(args) -> int`.
Command modules are light to import: their heavy imports wait for their run(), so `pico eval`
never loads rclpy and `pico gen` never loads torch. The learned planners are registered in sim's
planner registry here (models.planners.register, no torch), the layer that may import both.
 Bad input (sim.errors.InputError: a missing or malformed file, a flag out of range) ends any
command with one line on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import sys

import models.commands.ablate
import models.commands.datagen
import models.commands.export
import models.commands.train
import pico_ros.commands.bench
import pico_ros.commands.bridge_check
import pico_ros.commands.demo
import pico_ros.commands.fake_agv
import pico_ros.commands.replay
import pico_ros.commands.run
import sim.commands.eval
import sim.commands.gen
import sim.commands.plan
import sim.commands.plot
from models.planners import register as register_learned_planners

# command -> module, in the order a user meets them.
COMMANDS = {
    "demo": pico_ros.commands.demo,
    "gen": sim.commands.gen,
    "eval": sim.commands.eval,
    "ablate": models.commands.ablate,
    "replay": pico_ros.commands.replay,
    "plot": sim.commands.plot,
    "plan": sim.commands.plan,
    "bench": pico_ros.commands.bench,
    "datagen": models.commands.datagen,
    "train": models.commands.train,
    "export": models.commands.export,
    "run": pico_ros.commands.run,
    "fake-agv": pico_ros.commands.fake_agv,
    "bridge-check": pico_ros.commands.bridge_check,
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = COMMANDS
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in cmds:
        lines = ["usage: pico <command> [options]", "", "commands:"]
        for name, mod in cmds.items():
            lines.append(f"  {name:<12} {mod.HELP}")
        print("\n".join(lines))
        if argv and argv[0] not in ("-h", "--help"):
            print(f"\npico: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        return 0
    register_learned_planners()  # `pico`, `pico-heuristic` for pico eval (sim.registry)
    mod = cmds[argv[0]]
    parser = argparse.ArgumentParser(prog=f"pico {argv[0]}", description=mod.HELP)
    mod.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    from sim.errors import InputError

    try:
        return int(mod.run(args) or 0)
    except InputError as e:
        print(f"pico {argv[0]}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
