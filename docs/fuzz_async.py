"""The asynchronous fleet under lost reports, fuzzed (docs/delays.md, "Asynchronous execution"):
the ROS pieces of `pico run --async --bridges fake` on one virtual clock (pico_ros.virtual_fleet:
the fake AGVs with jitter and stalls, the agent processes' AsyncBus, the monitor's FleetWatch), on
random maps with the shipped model and the default preset, each report dropped for each receiving
agent with probability LOSS. Prints per seed SR, VC / SW / NM, the makespan (s), the moves and
the overlapping occupancy intervals (sim.occupancy.overlaps, an independent check: must be 0).

    .venv/bin/python docs/fuzz_async.py AGENTS SIDE DENSITY LOSS FIRST_SEED LAST_SEED
    .venv/bin/python docs/fuzz_async.py 12 10 0.15 0.2 2 41
"""
from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from models.async_agents import make_agents  # noqa: E402
from pico_ros.async_protocol import AsyncConfig  # noqa: E402
from pico_ros.fake_agv import FakeAgvConfig  # noqa: E402
from pico_ros.virtual_fleet import run_virtual  # noqa: E402
from sim.occupancy import overlaps  # noqa: E402
from tests.test_agent_node import random_instance  # noqa: E402


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    n, side, first, last = int(argv[0]), int(argv[1]), int(argv[4]), int(argv[5])
    density, loss = float(argv[2]), float(argv[3])
    print(f"{n} agents, {side}x{side} maps at density {density}, reports lost {loss}, fake AGVs: move 1 s +- 0.3, "
          f"stalls 0.1 up to 2 s; 90 s of virtual time; seeds {first}..{last}")
    bad = solved = 0
    for seed in range(first, last + 1):
        inst = random_instance(seed, side=side, n=n, density=density)
        robot = FakeAgvConfig(move_s=1.0, jitter_s=0.3, stall_prob=0.1, stall_max_s=2.0, seed=seed)
        rec, _ = run_virtual(inst, make_agents({"preset": "fleet"}), AsyncConfig(n, loss=loss, loss_seed=seed), robot,
                             [list(range(0, n, 2)), list(range(1, n, 2))], 90.0, dt=0.02, key=bytes(range(32)))
        over = len(overlaps(rec["occupancy"]))
        bad += bool(rec["VC"] or rec["SW"] or over)
        solved += rec["SR"] == 100.0
        print(seed, f"SR {rec['SR']:.0f} VC {rec['VC']} SW {rec['SW']} NM {rec['NM']} makespan {rec['makespan_s']} s "
              f"moves {rec['moves']} overlaps {over}", flush=True)
    print(f"total over {last - first + 1} episodes: {solved} solved within 90 s, {bad} with a conflict or an overlap")


if __name__ == "__main__":
    main(sys.argv[1:])
