"""`pico bench <target>`: the benchmarks that back every speed claim; each prints its figures."""
from __future__ import annotations

import models.benchmark
import models.lifelong_bench
import pico_ros.benchmark
import pico_ros.fuzz
import sim.benchmarks.lacam
import sim.benchmarks.odrmstar
import sim.benchmarks.sim

HELP = "benchmarks: sim | odrmstar | lacam | model | lifelong | ros | fuzz"
# target -> its module: `add_arguments(parser)`, `run_benchmark(args)` (light to import: heavy
# imports wait for the run)
TARGETS = {
    "sim": sim.benchmarks.sim,
    "odrmstar": sim.benchmarks.odrmstar,
    "lacam": sim.benchmarks.lacam,
    "model": models.benchmark,
    "lifelong": models.lifelong_bench,
    "ros": pico_ros.benchmark,
    "fuzz": pico_ros.fuzz,
}


def add_arguments(p):
    sub = p.add_subparsers(dest="target", required=True)
    for name, m in TARGETS.items():
        m.add_arguments(sub.add_parser(name, help=(m.__doc__ or "").strip().splitlines()[0]))


def run(args) -> int:
    return int(TARGETS[args.target].run_benchmark(args) or 0)
