"""`pico gen`: write a random suite in the pico-saved folder layout.

<OUT>/<S>x<S>/<N>agents_density<D>/idKK.map and idKK.scen, one cell per (size, agents, density);
with `--layout warehouse` <OUT>/<S>rows/<N>agents_warehouse/, each map S rows of shelf blocks and
aisles with a drawn layout, 1-2x as wide (sim.generate.draw_warehouse).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HELP = "generate a random instance suite (MovingAI files, pico-saved folder layout)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="suite root folder")
    parser.add_argument("--size", type=int, nargs="+", default=[20], help="map sides (default 20)")
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 16, 32, 64], help="agents per instance")
    parser.add_argument("--density", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3],
                        help="obstacle probability per cell (i.i.d. Bernoulli)")
    parser.add_argument("--layout", choices=["random", "warehouse"], default="random",
                        help="random: i.i.d. obstacles (--density); warehouse: shelf blocks and aisles, "
                             "--size rows, 1-2x as wide, a layout drawn per map (--density not used)")
    parser.add_argument("--count", type=int, default=100, help="instances per cell (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("--force", action="store_true", help="overwrite existing files")


def cell_dir(root: Path, size: int, agents: int, density: float | None) -> Path:
    # `:g` gives pico-saved's names: density0, density0.1, ...; None: a warehouse cell (S rows, widths vary)
    if density is None:
        return Path(root) / f"{size}rows" / f"{agents}agents_warehouse"
    return Path(root) / f"{size}x{size}" / f"{agents}agents_density{density:g}"


def instance_rng(seed: int, size: int, agents: int, density: float | None, index: int) -> np.random.Generator:
    """Each instance's own stream, so adding cells or instances never changes the others."""
    code = 2_000_000 if density is None else round(density * 1_000_000)  # warehouse: outside [0, 1)
    return np.random.default_rng([seed, size, agents, code, index])


def _warehouse(size: int, agents: int, rng: np.random.Generator):
    from sim.generate import draw_warehouse

    inst = draw_warehouse(size, agents, rng)
    if inst.n_agents < agents:
        raise ValueError(f"{agents} agents cannot fit on the {inst.name} floor ({int((~inst.grid).sum())} free cells)")
    return inst


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sim.generate import GenConfig, generate
    from sim.movingai import save_instance

    if args.count < 1 or args.seed < 0:
        print("pico gen: --count must be >= 1 and --seed >= 0", file=sys.stderr)
        return 2
    cells = []
    densities = [None] if args.layout == "warehouse" else args.density
    for size in args.size:
        for agents in args.agents:
            for density in densities:
                try:
                    cfg = None if density is None else GenConfig(size=size, density=density, n_agents=agents)
                except ValueError as e:
                    print(f"pico gen: {e}", file=sys.stderr)
                    return 2
                cells.append((size, agents, density, cfg))
    width = max(2, len(str(args.count - 1)))
    stems = [f"id{k:0{width}d}" for k in range(args.count)]
    if not args.force:
        for size, agents, density, _ in cells:
            existing = cell_dir(args.out, size, agents, density) / f"{stems[0]}.map"
            if existing.exists():
                print(f"pico gen: {existing} exists (use --force to overwrite)", file=sys.stderr)
                return 1

    t0 = time.perf_counter()
    with tqdm(total=len(cells) * args.count, desc="pico gen", unit="inst", file=sys.stderr) as bar:
        for size, agents, density, cfg in cells:
            folder = cell_dir(args.out, size, agents, density)
            for k, stem in enumerate(stems):
                rng = instance_rng(args.seed, size, agents, density, k)
                try:
                    inst = _warehouse(size, agents, rng) if cfg is None else generate(cfg, rng)
                except ValueError as e:  # too many agents for this draw's free cells
                    print(f"\npico gen: {folder / stem}: {e}", file=sys.stderr)
                    return 1
                save_instance(inst, folder, stem)
                bar.update()
    n = len(cells) * args.count
    print(f"pico gen: wrote {n} instances ({2 * n} files) in {len(cells)} cells under {args.out} "
          f"in {time.perf_counter() - t0:.1f} s (seed {args.seed})")
    return 0
