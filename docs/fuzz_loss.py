"""Lost and late messages, fuzzed (docs/delays.md, "Lost messages, fuzzed"): perceiving agents
over the in-memory wire of the tests (the protocol of the ROS nodes without DDS), each peer message
lost with probability LOSS (with --late Q, a share Q of the others held back 0.05-0.5 s on the
wire, past the 0.2 s phase deadline for most), moves stalled with probability P for 1..K ticks
(P = 0: no delays), the phase deadlines passing whenever a message is missing; per seed a random
map, the shipped model, the default preset (or --preset NAME, --rules). Prints per seed SR, MS, the
physical conflicts (VC / SW / NM) and the moves the world refused (CA: an agent commanded a move
into a cell taken at that moment), then the totals.

    .venv/bin/python docs/fuzz_loss.py AGENTS SIDE DENSITY LOSS P K STEPS FIRST_SEED LAST_SEED \
        [--no-safe] [--preset NAME] [--rules simultaneous] [--late Q]
    .venv/bin/python docs/fuzz_loss.py 24 12 0.1 0.1 0.02 5 40 100 139
"""
from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from models.export import load_model  # noqa: E402
from models.policy import DEFAULT_MODEL  # noqa: E402
from pico_ros.params import AgentConfig  # noqa: E402
from sim.settings import PRESETS  # noqa: E402
from tests.test_agent_node import random_instance  # noqa: E402
from tests.test_loss import perceiving_run  # noqa: E402


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    safe = "--no-safe" not in argv
    argv = [a for a in argv if a != "--no-safe"]
    opts = {"--preset": "fleet", "--rules": "pico", "--late": "0"}
    for flag in opts:
        if flag in argv:
            i = argv.index(flag)
            opts[flag], argv = argv[i + 1], argv[:i] + argv[i + 2:]
    preset, rules, late = opts["--preset"], opts["--rules"], float(opts["--late"])
    n, side, density, loss, p, k, steps, first, last = argv
    n, side, steps, p, k = int(n), int(side), int(steps), float(p), int(k)
    model = load_model(DEFAULT_MODEL)
    total, hit, solved = Counter(), 0, 0
    print(f"{n} agents, {side}x{side} maps at density {density}, loss {loss}, delays {p} / {k}, {steps} ticks, "
          f"late {late}, preset {preset}, rules {rules}, safe {'on' if safe else 'off'}, seeds {first}..{last}")
    for seed in range(int(first), int(last) + 1):
        inst = random_instance(seed, side=side, n=n, density=float(density))
        cfg = AgentConfig(n_agents=n, settings=PRESETS[preset], preset=preset, rules=rules, safe=safe,
                          loss=float(loss), loss_seed=seed, phase_deadline_s=0.2)
        env, cores, _ = perceiving_run(model, inst, cfg, [list(range(0, n, 2)), list(range(1, n, 2))], steps,
                                       delays=(p, k) if p > 0 else None, seed=seed, late=late)
        rec = env.records()[0]
        agents = sum((c.counters for c in cores.values()), start=Counter())
        row = {m: rec[m] for m in ("CA", "VC", "SW", "NM")}
        row.update({c: agents[c] for c in ("lost", "held_for_unheard", "held_for_silent", "held")})
        total.update(row)
        hit += any(row[m] for m in ("CA", "VC", "SW", "NM"))
        solved += rec["SR"] == 100.0
        print(seed, f"SR {rec['SR']:.0f} MS {rec['MS']}", " ".join(f"{m} {v}" for m, v in row.items()), flush=True)
    print(f"total over {int(last) - int(first) + 1} episodes ({solved} solved, {hit} with a conflict or a refused move):",
          " ".join(f"{m} {v}" for m, v in total.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
