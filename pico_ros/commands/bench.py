"""`pico bench <target>`: the benchmarks that back every speed claim; each prints its figures."""
from __future__ import annotations

import importlib

HELP = "benchmarks: sim | odrmstar | model | ros | fuzz"
TARGETS = {
    "sim": "sim.benchmarks.sim",
    "odrmstar": "sim.benchmarks.odrmstar",
    "model": "models.benchmark",
    "ros": "pico_ros.benchmark",
    "fuzz": "pico_ros.fuzz",
}


def add_arguments(p):
    sub = p.add_subparsers(dest="target", required=True)
    for name, mod in TARGETS.items():
        try:
            m = importlib.import_module(mod)
        except ImportError as e:  # a part not built yet on this checkout
            sub.add_parser(name, help=f"(unavailable: {e})")
            continue
        m.add_arguments(sub.add_parser(name, help=(m.__doc__ or "").strip().splitlines()[0]))


def run(args) -> int:
    return int(importlib.import_module(TARGETS[args.target]).run_benchmark(args) or 0)
