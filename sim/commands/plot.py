"""`pico plot`: eval results against the paper, or training curves, as a PNG."""
from __future__ import annotations

import sys

HELP = "plot `pico eval` results (or a model card's) against the paper, or a training log"


def add_arguments(p):
    p.add_argument("inputs", nargs="+", help="eval JSON files or model cards, [LABEL=]FILE[#BLOCK] (a card's "
                   "block, default eval; e.g. card.json#eval_unstick); with --log: one log.jsonl")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--metric", default=None, choices=["SR", "CA", "CO", "MS", "CR", "TM", "throughput",
                                                      "tasks_finished", "errands_finished", "mean_task_latency",
                                                      "longest_wait", "longest_errand", "agent_steps_per_s"],
                   help="default SR; lifelong results (`pico eval --lifelong`): the metric over the agent "
                        "count, default throughput")
    p.add_argument("--no-paper", action="store_true", help="without the paper's PICO line (lifelong: without "
                   "the LoRR default planner's)")
    p.add_argument("--log", action="store_true", help="inputs is a training log (JSON lines)")
    p.add_argument("--keys", nargs="+", default=["loss", "acc_action", "acc_action_stuck"],
                   help="--log: the columns to plot")


def _lifelong(inputs) -> bool:
    """Whether the first input is a `pico eval --lifelong` result."""
    import json
    from pathlib import Path

    path = inputs[0].partition("=")[2] if "=" in inputs[0] else inputs[0]
    try:
        data = json.loads(Path(path.partition("#")[0]).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and bool((data.get("results") or [data])[0].get("lifelong"))


def run(args) -> int:
    from sim.plot import LIFELONG_METRICS, load_cells, load_lifelong, plot_curve, plot_eval, plot_log

    try:
        if args.log:
            out = plot_log(args.inputs[0], args.out, args.keys)
        elif _lifelong(args.inputs):
            metric = args.metric or "throughput"
            if metric not in LIFELONG_METRICS + ("CA", "CO"):
                raise ValueError(f"--metric {metric} is not a lifelong metric ({', '.join(LIFELONG_METRICS)}, CA, CO)")
            merged: dict[str, list] = {}  # one line per label: the cells of several files join
            for item in args.inputs:
                label, _, path = item.partition("=") if "=" in item else ("", "", item)
                for planner, cells in load_lifelong(path):
                    merged.setdefault(f"{label} {planner}".strip(), []).extend(cells)
            out = plot_curve(list(merged.items()), args.out, metric, reference=not args.no_paper)
        else:
            args.metric = args.metric or "SR"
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
