"""An animated GIF of an episode (Pillow): the grid, each agent's goal and its path step by step.

Colours match the RViz markers (pico_msgs_py.markers: golden-ratio hues by agent id). Paths are
MovingAI [x, y] = [col, row] per step from t = 0, as the sim node's results hold them.
"""
from __future__ import annotations

import colorsys
from pathlib import Path

import numpy as np

FREE, OBSTACLE, GRID_LINE = (250, 250, 250), (60, 60, 70), (220, 220, 225)


def agent_rgb(agent: int) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb((agent * 0.618034) % 1.0, 0.75, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


_FIXED = (FREE, OBSTACLE, GRID_LINE, (200, 0, 0), (0, 0, 0))  # palette indices 0..4
_N_COLOURS = 256 - len(_FIXED)


def _palette() -> list[int]:
    """One fixed palette for every frame (drawing in "P" mode is far cheaper than quantising)."""
    cols = list(_FIXED) + [agent_rgb(i) for i in range(_N_COLOURS)]
    return [v for rgb in cols for v in rgb]


def _colour(agent: int) -> int:
    return len(_FIXED) + agent % _N_COLOURS


def _background(grid: np.ndarray, cell: int, goals: np.ndarray):
    from PIL import Image, ImageDraw

    h, w = grid.shape
    img = Image.new("P", (w * cell, h * cell), 0)
    img.putpalette(_palette())
    d = ImageDraw.Draw(img)
    for r, c in np.argwhere(grid).tolist():
        d.rectangle([c * cell, r * cell, (c + 1) * cell - 1, (r + 1) * cell - 1], fill=1)
    for k in range(1, max(h, w)):
        d.line([(k * cell, 0), (k * cell, h * cell)], fill=2)
        d.line([(0, k * cell), (w * cell, k * cell)], fill=2)
    q = cell // 4
    for i, (r, c) in enumerate(np.asarray(goals).tolist()):
        d.rectangle([c * cell + q, r * cell + q, (c + 1) * cell - 1 - q, (r + 1) * cell - 1 - q],
                    outline=_colour(i), width=max(1, cell // 8))
    return img


def render_episode(grid: np.ndarray, paths: list, goals: np.ndarray, out, cell: int = 16,
                   frame_ms: int = 120, title: str = "") -> Path:
    """Write the GIF to `out`; returns its path. grid (H, W) bool, goals (N, 2) (row, col)."""
    from PIL import ImageDraw

    grid = np.asarray(grid, bool)
    if grid.ndim != 2 or not paths:
        raise ValueError("render_episode needs a 2-D grid and at least one path")
    steps = max(len(p) for p in paths)
    base = _background(grid, cell, goals)
    frames = []
    m = max(1, cell // 8)
    for t in range(steps):
        img = base.copy()
        d = ImageDraw.Draw(img)
        for i, p in enumerate(paths):
            x, y = p[min(t, len(p) - 1)]
            d.ellipse([x * cell + m, y * cell + m, (x + 1) * cell - 1 - m, (y + 1) * cell - 1 - m],
                      fill=_colour(i), outline=4)
        d.text((2, 1), f"{title} t={t}".strip(), fill=3)
        frames.append(img)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=frame_ms, loop=0)
    return out
