"""What-if runs of `pico eval` with the claims settled by longer chains or PIBT planned over a
wider neighbourhood than an agent hears (docs/lifelong.md, "The jam at 1000 agents: what-ifs").
Neither is something the agents can do today (the claims of agents beyond the view would have to
be relayed); the runs measure what it would be worth before anyone builds it.

    .venv/bin/python docs/lifelong_whatif.py [--depth D|none] [--radius R] -- PICO_EVAL_ARGS...
    .venv/bin/python docs/lifelong_whatif.py --depth none -- --lifelong --steps 600 --rules simultaneous \
        --lorr $L/warehouse_small_r2_1000.json --planner pico --preset warehouse --redispatch --swap-tasks --max-working 0.3

--depth: the claim round (sim.coordinate.resolve) follows chains of D links instead of the agents'
3 (none: any length); --radius: each agent's PIBT (sim.push.plan) runs over the agents within R
cells instead of its 5.
"""
from __future__ import annotations

import argparse
import sys
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from models import policy  # noqa: E402
from pico_ros.cli import main as pico  # noqa: E402
from sim import coordinate, push  # noqa: E402


def patched(module, name: str, fn) -> types.SimpleNamespace:
    """A stand-in for `module` whose `name` is `fn` (the policy module's view only)."""
    return types.SimpleNamespace(**{**vars(module), name: fn})


def main(argv: list[str]) -> int:
    if "--" not in argv:
        raise SystemExit("usage: lifelong_whatif.py [--depth D|none] [--radius R] -- PICO_EVAL_ARGS...")
    i = argv.index("--")
    p = argparse.ArgumentParser()
    p.add_argument("--depth", default=None)
    p.add_argument("--radius", type=int, default=None)
    args = p.parse_args(argv[:i])
    if args.depth is not None:
        depth = None if args.depth == "none" else int(args.depth)
        resolve = coordinate.resolve
        policy.coordinate = patched(coordinate, "resolve", lambda grid, pos, claims, p, rules="pico", depth_=None:
                                    resolve(grid, pos, claims, p, depth=depth, rules=rules))
    if args.radius is not None:
        plan = push.plan
        policy.push = patched(push, "plan", lambda *a, **k: plan(*a, **{**k, "radius": args.radius}))
    print(f"what-if: claims settled with chains of {args.depth or 3} links, PIBT over radius {args.radius or push.VIEW}",
          file=sys.stderr)
    sys.argv = ["pico", "eval", *argv[i + 1:]]
    return pico()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
