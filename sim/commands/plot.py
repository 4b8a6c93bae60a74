"""`pico plot`: eval results against the paper, or training curves, as a PNG."""
from __future__ import annotations

import sys

HELP = "plot `pico eval` results (or a model card's) against the paper, or a training log"


def add_arguments(p):
    p.add_argument("inputs", nargs="+", help="eval JSON files or model cards, [LABEL=]FILE[#BLOCK] (a card's "
                   "block, default eval; e.g. card.json#eval_unstick); with --log: one log.jsonl")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--metric", default="SR", choices=["SR", "CA", "CO", "MS", "CR", "TM"])
    p.add_argument("--no-paper", action="store_true", help="without the paper's PICO line")
    p.add_argument("--log", action="store_true", help="inputs is a training log (JSON lines)")
    p.add_argument("--keys", nargs="+", default=["loss", "acc_action", "acc_action_stuck"],
                   help="--log: the columns to plot")


def run(args) -> int:
    from sim.plot import load_cells, plot_eval, plot_log

    try:
        if args.log:
            out = plot_log(args.inputs[0], args.out, args.keys)
        else:
            series = []
            for item in args.inputs:
                label, _, spec = item.partition("=") if "=" in item else ("", "", item)
                path, _, block = spec.partition("#")
                series.append((label or spec, load_cells(path, block or None)))
            out = plot_eval(series, args.out, args.metric, paper=not args.no_paper)
    except (OSError, ValueError, KeyError) as e:
        print(f"pico plot: {e}", file=sys.stderr)
        return 1
    print(f"plot written to {out}")
    return 0
