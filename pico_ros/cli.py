"""`pico <command> ...`: one console command; each subcommand lives in its own module.

A command module exposes `HELP` (one line), `add_arguments(parser)` and `run(args) -> int`.
Modules are imported only when their command runs, so `pico eval` never loads rclpy and
`pico gen` never loads torch. Bad input (sim.errors.InputError: a missing or malformed file, a
flag out of range) ends any command with one line on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys

# command -> module. Keep sorted by the order a user meets them.
COMMANDS = {
    "demo": "pico_ros.commands.demo",
    "gen": "sim.commands.gen",
    "eval": "sim.commands.eval",
    "replay": "sim.commands.replay",
    "plot": "sim.commands.plot",
    "plan": "sim.commands.plan",
    "bench": "pico_ros.commands.bench",
    "datagen": "models.commands.datagen",
    "train": "models.commands.train",
    "export": "models.commands.export",
    "run": "pico_ros.commands.run",
}


def _available() -> dict[str, str]:
    out = {}
    for name, mod in COMMANDS.items():
        if importlib.util.find_spec(mod) is not None:
            out[name] = mod
    return out


def main(argv: list[str] | None = None) -> int:
    # OpenMP threads that spin while waiting make torch ~5x slower on a busy 2-core machine
    # (measured); must be set before torch loads.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = _available()
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in cmds:
        lines = ["usage: pico <command> [options]", "", "commands:"]
        for name, mod in cmds.items():
            lines.append(f"  {name:<8} {importlib.import_module(mod).HELP}")
        print("\n".join(lines))
        if argv and argv[0] not in ("-h", "--help"):
            print(f"\npico: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        return 0
    mod = importlib.import_module(cmds[argv[0]])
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
