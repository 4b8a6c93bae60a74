"""The README's generated tables, so that they cannot drift from the code and the model card:
the settings and their value in each preset (sim/settings.py), the default's results on the
paper's 20x20 benchmark (models/pico_default.card.json, block `eval_coordinate`: the fleet preset's
figures), and the ablation line (the card's block `ablation`, written by `pico ablate --card`). tests/test_docs.py fails when README.md does not hold them as printed here; after
changing a setting or the card, run `.venv/bin/python docs/readme_tables.py` and paste.
"""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from sim import settings  # noqa: E402

CARD = ROOT / "models" / "pico_default.card.json"
RESULTS_BLOCK = "eval_coordinate"  # the card's figures of the fleet preset
DENSITIES = (0.0, 0.1, 0.2, 0.3)
# The paper's PICO, Table I, 20x20 (FACTS section 1): SR per density 0 / 0.1 / 0.2 / 0.3.
PAPER_SR = {8: (100, 96, 55, 25), 16: (100, 95, 57, 7), 32: (100, 75, 19, 0), 64: (83, 13, 0, 0)}
RESULTS_COMMAND = ("pico eval --planner pico --suite "
                   "../shared/benchmarks/pico-saved/20x20/{8,16,32,64}agents_density{0,0.1,0.2,0.3} --per-cell 100")


def _value(v) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    return f"{v:g}" if isinstance(v, float) else str(v)


def settings_table() -> str:
    names = list(settings.PRESETS)
    rows = ["| setting (flag) | " + " | ".join(names) + " | what it does |", "|---|" + "---|" * len(names) + "---|"]
    for f in dataclasses.fields(settings.Settings):
        vals = " | ".join(_value(getattr(settings.PRESETS[n], f.name)) for n in names)
        rows.append(f"| `{settings.flag_of(f.name)}` | {vals} | {f.metadata['help']} |")
    return "\n".join(rows)


def results_table() -> str:
    block = json.loads(CARD.read_text())[RESULTS_BLOCK]
    cells = {(c["agents"], c["density"]): c for c in block["cells"]}
    head = " | ".join(f"d={d:g}" for d in DENSITIES)
    rows = [f"| agents | SR {head} | paper's PICO SR | MS (d=0 / .1 / .2 / .3) |",
            "|---|" + "---|" * len(DENSITIES) + "---|---|"]
    for n in sorted(PAPER_SR):
        sr = " | ".join(f"{cells[(n, d)]['SR']:g}" for d in DENSITIES)
        ms = " / ".join(f"{cells[(n, d)]['MS']:.0f}" for d in DENSITIES)
        rows.append(f"| {n} | {sr} | {' / '.join(map(str, PAPER_SR[n]))} | {ms} |")
    solved = sum(round(c["SR"] * c["episodes"] / 100) for c in cells.values())
    total = sum(c["episodes"] for c in cells.values())
    ca, co = max(c["CA"] for c in cells.values()), max(c["CO"] for c in cells.values())
    paper = sum(sum(v) for v in PAPER_SR.values()) * block["per_cell"] // 100
    rows.append("")
    rows.append(f"{solved} of {total} episodes solved (the paper's PICO: {paper}); collisions per episode, "
                f"largest cell mean: CA {ca:g}, CO {co:g}.")
    return "\n".join(rows)


def ablation_line() -> str:
    """What the network adds over the same rules without it, from the card's `ablation` block."""
    block = json.loads(CARD.read_text())["ablation"]
    modes = block["modes"]
    full, base = modes["full"], modes["no_network"]
    per_cell = full["cells"][0]["episodes"]
    dense = [(32, 0.3), (64, 0.1), (64, 0.2), (64, 0.3)]
    sr = {m: {(c["agents"], c["density"]): c["SR"] for c in modes[m]["cells"]} for m in ("full", "no_network")}
    gaps = ", ".join(f"{n}/{d:g} {sr['full'][(n, d)] - sr['no_network'][(n, d)]:+g}" for n, d in dense)
    ms = {m: sum(c["MS"] for c in modes[m]["cells"]) / len(modes[m]["cells"]) for m in ("full", "no_network")}
    return (f"`{block['command']}`: the network {full['SR_sum']:g} against {base['SR_sum']:g} summed SR without it "
            f"({per_cell} per cell; dense cells {gaps}), mean makespan {ms['full']:.1f} against {ms['no_network']:.1f}.")


if __name__ == "__main__":
    print(settings_table())
    print()
    print(results_table())
    print()
    print(RESULTS_COMMAND)
    print()
    print(ablation_line())
