"""`pico demo`: the README's run command (`make demo`).

Runs the main job, `pico run`, on the shipped default model when the ROS runtime and a model are
installed; until then it evaluates the greedy baseline on the 20x20, 16-agent benchmark cells.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

HELP = "the main job on the shipped default (what `make demo` runs)"


def add_arguments(p):
    from sim.paths import benchmarks_dir

    p.add_argument("--suite", default=str(benchmarks_dir() / "20x20"), help="benchmark folder")


def run(args) -> int:
    from pico_ros.cli import main

    if importlib.util.find_spec("pico_ros.commands.run") is not None:
        return main(["run"])
    cells = sorted(Path(args.suite).glob("16agents_density*"))
    if not cells:
        raise SystemExit(f"no 16-agent cells under {args.suite}")
    out = Path("results")
    out.mkdir(exist_ok=True)
    return main(["eval", "--planner", "greedy", "--suite", *map(str, cells),
                 "--json", str(out / "demo_greedy.json")])
