"""`pico gen`: write a random suite in the pico-saved folder layout.

<OUT>/<S>x<S>/<N>agents_density<D>/idKK.map and idKK.scen, one cell per (size, agents, density).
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
    parser.add_argument("--count", type=int, default=100, help="instances per cell (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("--force", action="store_true", help="overwrite existing files")


def cell_dir(root: Path, size: int, agents: int, density: float) -> Path:
    # `:g` gives pico-saved's names: density0, density0.1, ...
    return Path(root) / f"{size}x{size}" / f"{agents}agents_density{density:g}"


def instance_rng(seed: int, size: int, agents: int, density: float, index: int) -> np.random.Generator:
    """Each instance's own stream, so adding cells or instances never changes the others."""
    return np.random.default_rng([seed, size, agents, round(density * 1_000_000), index])


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sim.generate import GenConfig, generate
    from sim.movingai import save_instance

    if args.count < 1 or args.seed < 0:
        print("pico gen: --count must be >= 1 and --seed >= 0", file=sys.stderr)
        return 2
    cells = []
    for size in args.size:
        for agents in args.agents:
            for density in args.density:
                try:
                    cfg = GenConfig(size=size, density=density, n_agents=agents)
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
                    inst = generate(cfg, rng)
                except ValueError as e:  # too many agents for this draw's free cells
                    print(f"\npico gen: {folder / stem}: {e}", file=sys.stderr)
                    return 1
                save_instance(inst, folder, stem)
                bar.update()
    n = len(cells) * args.count
    print(f"pico gen: wrote {n} instances ({2 * n} files) in {len(cells)} cells under {args.out} "
          f"in {time.perf_counter() - t0:.1f} s (seed {args.seed})")
    return 0
