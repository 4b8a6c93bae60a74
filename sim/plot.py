"""Plots of `pico eval` results against the paper, and of training logs (`pico plot`).

Eval inputs are `pico eval --json` files or model cards (their `eval`, `eval_unstick`, `eval_shield`, `eval_coordinate` blocks):
one panel per (map size, agent count), the metric over obstacle density, one line per input, the
paper's PICO dashed where it published the metric. Training logs are JSON lines (`log.jsonl` of
`pico train`): the chosen keys over wall-clock minutes, train and validation rows apart.
"""
from __future__ import annotations

import json
from pathlib import Path

from .paper import DENSITIES, PAPER


def load_cells(path, block: str | None = None) -> list[dict]:
    """The per-cell results of an eval JSON, or of a card's `block` (default `eval`)."""
    data = json.loads(Path(path).read_text())
    if "cells" in data and block is None:
        cells = data["cells"]
    else:
        b = data.get(block or "eval")
        if not isinstance(b, dict) or "cells" not in b:
            raise ValueError(f"{path}: no per-cell results (no 'cells'{f' in {block!r}' if block else ''})")
        cells = b["cells"]
    for c in cells:
        if not {"size", "agents", "density"} <= set(c):
            raise ValueError(f"{path}: a cell without size / agents / density")
    return cells


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, out) -> Path:
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_eval(series: list[tuple[str, list[dict]]], out, metric: str = "SR", paper: bool = True) -> Path:
    """series: (label, cells) pairs -> a PNG with one panel per (size, agents)."""
    plt = _pyplot()
    panels = sorted({(c["size"], c["agents"]) for _, cells in series for c in cells})
    if not panels:
        raise ValueError("nothing to plot: no cells")
    cols = min(4, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False, sharey=metric == "SR")
    for ax, (size, agents) in zip(axes.flat, panels):
        for label, cells in series:
            pts = sorted((c["density"], c[metric]) for c in cells if (c["size"], c["agents"]) == (size, agents))
            if pts:
                ax.plot(*zip(*pts), marker="o", label=label)
        ref = PAPER.get(metric, {}).get(agents) if paper and size == 20 else None
        if ref is not None:
            ax.plot(DENSITIES, ref, "k--", marker="x", label="paper PICO")
        ax.set_title(f"{size}x{size}, {agents} agents")
        ax.set_xlabel("obstacle density")
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    return _save(plt, fig, out)


LIFELONG_METRICS = ("throughput", "tasks_finished", "errands_finished", "mean_task_latency", "longest_wait",
                    "longest_errand", "agent_steps_per_s")


def load_lifelong(path) -> list[tuple[str, list[dict]]]:
    """(planner, cells) of each planner's block of a `pico eval --lifelong --json` file."""
    data = json.loads(Path(path).read_text())
    blocks = data["results"] if "results" in data else [data]
    if not all(b.get("lifelong") for b in blocks):
        raise ValueError(f"{path}: not the results of `pico eval --lifelong`")
    return [(b["planner"], b["cells"]) for b in blocks]


# Tasks finished in 1000 steps by the LoRR 2024 start kit's default scheduler and planner on
# warehouse_small (../shared/benchmarks/README.md: measured on this machine, 100 ms per step; its
# robots also pay for turning).
LORR_DEFAULT_TASKS = {100: 1487, 200: 2419, 400: 2507, 600: 1731}


def plot_curve(series: list[tuple[str, list[dict]]], out, metric: str = "throughput", reference: bool = True) -> Path:
    """Lifelong results: the metric over the agent count, one line per input (and planner), one
    panel per map (e.g. the throughput curve over 100..1000 agents). `reference`: the LoRR default
    planner's figures dashed on the warehouse_small panel (tasks finished or throughput of
    1000-step runs)."""
    plt = _pyplot()
    maps = sorted({(c["height"], c["width"]) for _, cells in series for c in cells})
    if not maps:
        raise ValueError("nothing to plot: no cells")
    fig, axes = plt.subplots(1, len(maps), figsize=(4.2 * len(maps), 3.2), squeeze=False)
    for ax, (h, w) in zip(axes.flat, maps):
        for label, cells in series:
            pts = sorted((c["agents"], c[metric]) for c in cells if (c["height"], c["width"]) == (h, w))
            if pts:
                ax.plot(*zip(*pts), marker="o", label=label)
        steps = {c.get("steps") for _, cells in series for c in cells if (c["height"], c["width"]) == (h, w)}
        if reference and (h, w) == (33, 57) and steps == {1000} and metric in ("throughput", "tasks_finished"):
            scale = 1000 if metric == "throughput" else 1
            ax.plot(list(LORR_DEFAULT_TASKS), [v / scale for v in LORR_DEFAULT_TASKS.values()], "k--", marker="x",
                    label="LoRR 2024 default")
        ax.set_title(f"{w}x{h} map, lifelong")
        ax.set_xlabel("agents")
        ax.set_ylabel(metric.replace("_", " ") + (" (tasks per step)" if metric == "throughput" else ""))
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(plt, fig, out)


def plot_log(path, out, keys: list[str]) -> Path:
    """Training curves: `keys` of a JSON-lines log over elapsed minutes, one panel per key."""
    plt = _pyplot()
    rows = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "elapsed_s" in r]
    if not rows:
        raise ValueError(f"{path}: no log rows with elapsed_s")
    fig, axes = plt.subplots(1, len(keys), figsize=(3.4 * len(keys), 2.8), squeeze=False)
    for ax, key in zip(axes.flat, keys):
        for split in sorted({r.get("split", "train") for r in rows}):
            pts = [(r["elapsed_s"] / 60, r[key]) for r in rows if r.get("split", "train") == split
                   and isinstance(r.get(key), (int, float))]
            if pts:
                ax.plot(*zip(*pts), marker="o" if split != "train" else None, label=split)
        ax.set_title(key)
        ax.set_xlabel("minutes")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(plt, fig, out)
