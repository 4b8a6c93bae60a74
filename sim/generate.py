"""Seeded random instances of the PRIMAL/PICO family.

A map is a square grid with i.i.d. Bernoulli(density) obstacles; starts are distinct free cells
drawn uniformly; each goal is drawn uniformly from the free cells of its start's connected region
that no earlier agent took as its goal (PRIMAL's mapf_gym does the same by rejection). A goal may
equal its own start or another agent's start, as in PRIMAL and the pico-saved test set.
Distinct goals always fit: a region holds at least as many cells as the starts inside it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.instance import Instance

# A size distribution: ((side, probability), ...); a density distribution: ("triangular", low, mode, high).
SizeSpec = int | tuple[tuple[int, float], ...]
DensitySpec = float | tuple[str, float, float, float]


@dataclass(frozen=True)
class GenConfig:
    """What to draw: `size` a side length or ((side, p), ...); `density` an obstacle probability
    or ("triangular", low, mode, high); `n_agents` agents per instance."""

    size: SizeSpec = 20
    density: DensitySpec = 0.0
    n_agents: int = 8

    def __post_init__(self):
        sides = self.sides
        if any(s < 1 for s in sides):
            raise ValueError(f"GenConfig: sides must be >= 1, got {sides}")
        if not isinstance(self.size, int):
            probs = np.array([p for _, p in self.size], dtype=float)
            if (probs < 0).any() or abs(probs.sum() - 1.0) > 1e-6:
                raise ValueError(f"GenConfig: size probabilities must be >= 0 and sum to 1, got {self.size}")
        if isinstance(self.density, (int, float)):
            if not 0.0 <= self.density < 1.0:
                raise ValueError(f"GenConfig: density must be in [0, 1), got {self.density}")
        else:
            kind, low, mode, high = self.density
            if kind != "triangular" or not (0.0 <= low <= mode <= high < 1.0) or low == high:
                raise ValueError(
                    f"GenConfig: density must be a float or ('triangular', low, mode, high) with "
                    f"0 <= low <= mode <= high < 1 and low < high, got {self.density}"
                )
        if self.n_agents < 1:
            raise ValueError(f"GenConfig: n_agents must be >= 1, got {self.n_agents}")
        if self.n_agents > min(sides) ** 2:
            raise ValueError(
                f"GenConfig: {self.n_agents} agents cannot fit on a {min(sides)}x{min(sides)} map"
            )

    @property
    def sides(self) -> tuple[int, ...]:
        return (self.size,) if isinstance(self.size, int) else tuple(int(s) for s, _ in self.size)


def _primal_family(low_side: int, high_side: int, high_density: float, n_agents: int) -> GenConfig:
    # PRIMAL's _setWorld: side in {lo, (lo+hi)/2, hi} w.p. .5/.25/.25 and
    # density ~ triangular(lo, .33 lo + .66 hi, hi) with lo = 0.
    mid = (low_side + high_side) // 2
    return GenConfig(
        size=((low_side, 0.5), (mid, 0.25), (high_side, 0.25)),
        density=("triangular", 0.0, round(0.66 * high_density, 6), high_density),
        n_agents=n_agents,
    )


# PRIMAL's training distribution: sides 10/40/70, density triangular(0, .33, .5), 8 agents.
PRIMAL_TRAIN = _primal_family(10, 70, 0.5, 8)
# The official PICO code's: sides 10/15/20, density triangular(0, .198, .3), 8 agents.
PICO_TRAIN = _primal_family(10, 20, 0.3, 8)
PRESETS = {"primal": PRIMAL_TRAIN, "pico": PICO_TRAIN}


def connected_regions(grid: np.ndarray) -> np.ndarray:
    """(H, W) int32 label of each free cell's 4-connected region (0, 1, ...); -1 on obstacles."""
    h, w = grid.shape
    # An obstacle border saves the bounds checks: neighbours of flat cell c are c +- 1, c +- (w + 2).
    free = np.pad(~np.asarray(grid, dtype=bool), 1).ravel().tolist()
    stride = w + 2
    labels = [-1] * len(free)
    n = 0
    for seed, ok in enumerate(free):
        if not ok or labels[seed] >= 0:
            continue
        labels[seed] = n
        stack = [seed]
        while stack:
            c = stack.pop()
            for nb in (c - stride, c + stride, c - 1, c + 1):
                if free[nb] and labels[nb] < 0:
                    labels[nb] = n
                    stack.append(nb)
        n += 1
    return np.array(labels, dtype=np.int32).reshape(h + 2, stride)[1:-1, 1:-1].copy()


def _draw_side(cfg: GenConfig, rng: np.random.Generator) -> int:
    if isinstance(cfg.size, int):
        return cfg.size
    probs = np.array([p for _, p in cfg.size], dtype=float)
    return cfg.sides[int(rng.choice(len(probs), p=probs / probs.sum()))]


def _draw_density(cfg: GenConfig, rng: np.random.Generator) -> float:
    if isinstance(cfg.density, (int, float)):
        return float(cfg.density)
    _, low, mode, high = cfg.density
    return float(rng.triangular(low, mode, high))


def place_agents(grid: np.ndarray, n_agents: int, rng: np.random.Generator, name: str = "") -> Instance:
    """Distinct random starts on the free cells of `grid`, goals as described in the module doc."""
    h, w = grid.shape
    free = np.flatnonzero(~grid.ravel())
    if n_agents > len(free):
        raise ValueError(
            f"{name or 'generate'}: {n_agents} agents cannot fit on a {h}x{w} map with "
            f"{len(free)} free cells (density {grid.mean():.3f})"
        )
    starts = rng.choice(free, size=n_agents, replace=False)
    labels = connected_regions(grid).ravel()
    # Cells of each region still free to be a goal; a taken goal is swap-removed.
    open_cells = {int(lab): free[labels[free] == lab].tolist() for lab in np.unique(labels[starts])}
    goals = np.empty(n_agents, dtype=np.int64)
    for i, s in enumerate(starts):
        cells = open_cells[int(labels[s])]
        k = int(rng.integers(len(cells)))
        goals[i] = cells[k]
        cells[k] = cells[-1]
        cells.pop()
    to_rc = lambda flat: np.stack(np.divmod(flat, w), axis=1)
    return Instance(grid, to_rc(starts), to_rc(goals), name=name)


def generate(cfg: GenConfig, rng: np.random.Generator) -> Instance:
    """One random instance drawn from `cfg`; the same rng state gives the same instance."""
    side = _draw_side(cfg, rng)
    density = _draw_density(cfg, rng)
    grid = rng.random((side, side)) < density
    name = f"gen-{side}x{side}-density{density:.3f}-{cfg.n_agents}agents"
    inst = place_agents(grid, cfg.n_agents, rng, name=name)
    inst.meta.update(size=side, density=density)
    return inst


@dataclass(frozen=True)
class WarehouseLayout:
    """A warehouse floor: rectangular shelf blocks in a grid, free aisles between them and a free
    border, as in the LoRR warehouse_small and MovingAI warehouse-10-20-10-2-1 maps."""

    shelf_len: int = 3  # cells of one block along a row
    shelf_rows: int = 2  # rows of one block
    aisle: int = 1  # free columns between blocks of a row
    gap: int = 1  # free rows between rows of blocks
    margin: int = 2  # free cells around the block area

    def __post_init__(self):
        for name in ("shelf_len", "shelf_rows", "aisle", "gap", "margin"):
            if getattr(self, name) < 1:
                raise ValueError(f"WarehouseLayout.{name} must be >= 1, got {getattr(self, name)}")


def draw_layout(rng: np.random.Generator) -> WarehouseLayout:
    """A layout drawn for training and validation maps: blocks of 2-8 x 1-2 cells, 1-2 wide aisles."""
    return WarehouseLayout(shelf_len=int(rng.integers(2, 9)), shelf_rows=int(rng.integers(1, 3)),
                           aisle=int(rng.integers(1, 3)), gap=int(rng.integers(1, 3)), margin=int(rng.integers(1, 4)))


def warehouse_grid(height: int, width: int, layout: WarehouseLayout) -> np.ndarray:
    """(height, width) bool obstacle grid of `layout`: as many whole blocks as fit inside the margin.
    Every free cell is connected (the border and the aisles surround each block)."""
    if height < 1 or width < 1:
        raise ValueError(f"warehouse_grid: the map must be at least 1x1, got {height}x{width}")
    grid = np.zeros((height, width), dtype=bool)
    l, m = layout, layout.margin
    rows = max(0, (height - 2 * m + l.gap) // (l.shelf_rows + l.gap))
    cols = max(0, (width - 2 * m + l.aisle) // (l.shelf_len + l.aisle))
    # the block area centred, so the spare cells split between the two borders
    r0 = (height - rows * (l.shelf_rows + l.gap) + l.gap) // 2
    c0 = (width - cols * (l.shelf_len + l.aisle) + l.aisle) // 2
    for i in range(rows):
        for j in range(cols):
            r, c = r0 + i * (l.shelf_rows + l.gap), c0 + j * (l.shelf_len + l.aisle)
            grid[r:r + l.shelf_rows, c:c + l.shelf_len] = True
    return grid


def _on_floor(grid: np.ndarray, layout: WarehouseLayout, n_agents: int, rng: np.random.Generator) -> Instance:
    h, w, l = grid.shape[0], grid.shape[1], layout
    name = f"warehouse-{h}x{w}-shelf{l.shelf_len}x{l.shelf_rows}-aisle{l.aisle}-gap{l.gap}-margin{l.margin}-{n_agents}agents"
    inst = place_agents(grid, n_agents, rng, name=name)
    inst.meta.update(size=max(h, w), density=float(grid.mean()), layout="warehouse")
    return inst


def generate_warehouse(height: int, width: int, n_agents: int, rng: np.random.Generator,
                       layout: WarehouseLayout | None = None) -> Instance:
    """One warehouse instance: `layout` (drawn when None), then starts and goals as place_agents draws them."""
    layout = draw_layout(rng) if layout is None else layout
    return _on_floor(warehouse_grid(height, width, layout), layout, n_agents, rng)


def draw_warehouse(height: int, n_agents: int, rng: np.random.Generator, min_free_per_agent: int = 1) -> Instance:
    """A warehouse floor of `height` rows, 1-2x as wide, with a drawn layout and n_agents agents
    capped at its free cells / min_free_per_agent (the training mixture and `pico gen --layout
    warehouse` draw their maps here)."""
    width = int(round(height * rng.uniform(1.0, 2.0)))
    layout = draw_layout(rng)
    grid = warehouse_grid(height, width, layout)
    return _on_floor(grid, layout, max(1, min(n_agents, int((~grid).sum()) // min_free_per_agent)), rng)
