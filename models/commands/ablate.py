"""`pico ablate`: the fleet setting with each of the five deciders of models.ablation, one table.

The judge of issue 16: does the network earn its place? Each mode runs `pico eval --planner pico
--preset fleet --ablation MODE` (the default preset of pico eval and pico run; another preset or
single settings may be given), on the same instances and seeds; the table shows SR / CA / MS per
cell and summed, then the full model against the no-network baseline. `--json OUT` writes
{mode: the JSON `pico eval --json` writes for it}; `--card` writes the table's figures, the
command and the model file's sha256 into the model's card (beside the file) under "ablation".
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HELP = "ablation table: the fleet setting with the network, without messages, priority, network or moves"

# Issue 16's targets for full against no_network.
TARGET_SUM, TARGET_CELL = 80, 12
DENSE_CELLS = ((32, 0.3), (64, 0.1), (64, 0.2), (64, 0.3))


def add_arguments(p):
    from sim import settings
    from sim.rules import RULES
    from sim.settings import ABLATIONS

    p.add_argument("--suite", required=True, nargs="+", help="folder(s) of .map/.scen pairs (any depth)")
    p.add_argument("--per-cell", type=int, default=None, help="only the first K instances per cell")
    p.add_argument("--agents", type=int, nargs="+", default=None, metavar="N",
                   help="each scenario's first N agents, one cell per count (MovingAI maps with their <map>-*.scen)")
    p.add_argument("--json", default=None, metavar="OUT", help="write {mode: pico eval's JSON} here")
    p.add_argument("--model", default=None, help="model file (default: the shipped one)")
    p.add_argument("--modes", nargs="+", default=list(ABLATIONS), choices=ABLATIONS, help="a subset, in this order")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=256)
    p.add_argument("--rules", default="pico", choices=list(RULES),
                   help="step rules, as pico eval --rules (the claims settle moves for them)")
    p.add_argument("--batch", type=int, default=100, help="episodes stepped together")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--card", action="store_true", help="write the table into the model's card (key 'ablation')")
    settings.add_arguments(p)  # --preset NAME (default fleet) and single settings; --modes picks the ablation


def run(args) -> int:
    from sim import settings
    from sim.evaluate import EvalConfig, evaluate, load_suite

    try:
        _, preset, overrides = settings.from_args(args)
        if "ablation" in overrides:
            raise ValueError("give the ablations with --modes, not --ablation")
        print(settings.describe(preset, overrides) + f"; modes {', '.join(args.modes)}")
        suite = load_suite(args.suite, args.per_cell, args.agents)
        results = {}
        for mode in args.modes:
            cfg = EvalConfig(rules=args.rules, max_steps=args.max_steps, seed=args.seed, batch=args.batch,
                             options={"model": args.model, "preset": preset, **overrides, "ablation": mode,
                                      "rules": args.rules})
            results[mode] = evaluate("pico", suite, cfg, progress=not args.quiet)
    except (FileNotFoundError, ValueError) as e:
        print(f"pico ablate: {e}", file=sys.stderr)
        return 1
    print(format_ablation(results))
    if args.card:
        print(f"card updated: {write_card(args.model, results, command(args, preset, overrides))}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1))
        print(f"results written to {args.json}")
    return 0


def command(args, preset: str, overrides: dict) -> str:
    """The command line that reproduces these results (for the card)."""
    import shlex

    from sim import settings
    from sim.settings import ABLATIONS

    argv = ["pico", "ablate", "--suite", *args.suite]
    if args.per_cell is not None:
        argv += ["--per-cell", str(args.per_cell)]
    if args.agents:
        argv += ["--agents", *map(str, args.agents)]
    if args.model:
        argv += ["--model", args.model]
    if list(args.modes) != list(ABLATIONS):
        argv += ["--modes", *args.modes]
    for name, default in (("seed", 0), ("max_steps", 256), ("rules", "pico")):
        if getattr(args, name) != default:
            argv += ["--" + name.replace("_", "-"), str(getattr(args, name))]
    argv += ["--preset", preset]
    for k, v in overrides.items():
        flag = settings.flag_of(k)
        argv += [flag if v is True else "--no-" + flag[2:]] if isinstance(v, bool) else [flag, str(v)]
    return shlex.join(argv)


def write_card(model, results: dict[str, dict], cmd: str) -> Path:
    """Put the per-cell SR / CA / MS of each mode, the sums, the verdict, the command and the
    model file's sha256 into the card beside the model file; returns the card's path."""
    import hashlib

    from models.export import card_path
    from models.policy import DEFAULT_MODEL

    path = Path(model) if model else DEFAULT_MODEL
    cp = card_path(path)
    card = json.loads(cp.read_text()) if cp.is_file() else {}
    modes = {m: {"SR_sum": sum(c["SR"] for c in r["cells"]),
                 "cells": [{k: c[k] for k in ("size", "agents", "density", "episodes", "SR", "CA", "MS")}
                           for c in r["cells"]]} for m, r in results.items()}
    by_mode = {m: {_key(c): c for c in r["cells"]} for m, r in results.items()}
    first = next(iter(results.values()))
    card["ablation"] = {"command": cmd, "model_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                        "options": {k: v for k, v in first["options"].items() if k != "ablation"},
                        "seed": first["seed"], "max_steps": first["max_steps"], "modes": modes,
                        "verdict": verdict(by_mode["full"], by_mode["no_network"])
                        if {"full", "no_network"} <= set(by_mode) else None}
    cp.write_text(json.dumps(card, indent=1) + "\n")
    return cp


def _key(c: dict) -> tuple:
    return c["size"], c["agents"], c["density"], c.get("map", "")  # map: a MovingAI map's name


def format_ablation(results: dict[str, dict]) -> str:
    """One row per cell, SR / CA / MS for each mode; the sums (SR, CA) and mean MS; then full
    against no_network where both ran."""
    modes = list(results)
    by_mode = {m: {_key(c): c for c in r["cells"]} for m, r in results.items()}
    cells = sorted({k for cs in by_mode.values() for k in cs})
    label = {k: f"{k[3] or f'{k[0]}x{k[0]}'} {k[1]:>3} d{k[2]:g}" for k in cells}
    lw, w = max([16, *(len(v) + 1 for v in label.values())]), 20
    lines = [f"{'cell':<{lw}}" + "".join(f"| {m:<{w - 2}}" for m in modes),
             f"{'':<{lw}}" + "".join(f"|{'SR':>6}{'CA':>6}{'MS':>7} " for _ in modes)]
    lines.append("-" * len(lines[0]))
    for k in cells:
        row = f"{label[k]:<{lw}}"
        for m in modes:
            c = by_mode[m].get(k)
            row += f"|{c['SR']:6.0f}{c['CA']:6.2f}{c['MS']:7.1f} " if c else f"|{'-':>19} "
        lines.append(row)
    lines.append("-" * len(lines[0]))
    row = f"{'sum (MS mean)':<{lw}}"
    for m in modes:
        cs = list(by_mode[m].values())
        row += f"|{sum(c['SR'] for c in cs):6.0f}{sum(c['CA'] for c in cs):6.2f}{_mean([c['MS'] for c in cs]):7.1f} "
    lines.append(row)
    if "full" in by_mode and "no_network" in by_mode:
        lines += ["", verdict(by_mode["full"], by_mode["no_network"])]
    return "\n".join(lines)


def verdict(full: dict, base: dict) -> str:
    """Issue 16's targets, full against no_network: +80 summed SR, +12 in each dense cell, CA 0."""
    shared = sorted(set(full) & set(base))
    gain = sum(full[k]["SR"] - base[k]["SR"] for k in shared)
    parts = [f"full - no_network: {gain:+.0f} summed SR over {len(shared)} cells (target >= +{TARGET_SUM})"]
    dense = [(k, full[k]["SR"] - base[k]["SR"]) for k in shared if k[0] == 20 and (k[1], k[2]) in DENSE_CELLS and not k[3]]  # the 20x20 family's
    if dense:
        parts.append("dense cells " + ", ".join(f"{k[1]}/{k[2]:g} {d:+.0f}" for k, d in dense)
                     + f" (target >= +{TARGET_CELL} each)")
    ca = [k for k in shared if full[k]["CA"] > 0]
    parts.append("CA 0 in every cell" if not ca else f"CA > 0 in {len(ca)} cells")
    return "; ".join(parts)


def _mean(v: list[float]) -> float:
    return sum(v) / len(v) if v else float("nan")
