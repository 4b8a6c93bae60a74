"""MovingAI .map/.scen files <-> Instance; the only place where x = col, y = row is converted.

Layout (../shared/benchmarks/README.md):
  .map:  `type octile`, `height H`, `width W`, `map`, then H rows of W cells.
  .scen: `version 1`, then one line per agent in agent order:
         bucket  map  width  height  start_x  start_y  goal_x  goal_y  optimal_length
The parser is strict: every problem raises its own InstanceError subclass whose message starts
with `<file>:<line>:`, so a broken file in a suite of thousands is found at once.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.distance import distance_maps
from sim.errors import InputError
from sim.generate import connected_regions
from sim.instance import Instance

# MovingAI terrain: '.', 'G' ground and 'S' swamp are passable; '@', 'O' out of bounds,
# 'T' trees and 'W' water are not (water is not enterable from ground).
FREE_CHARS = frozenset(".GS")
OBSTACLE_CHARS = frozenset("@OTW")


class InstanceError(InputError):
    """A bad .map/.scen file; `path` and `line` (1-based) locate the problem."""

    def __init__(self, path, line: int, detail: str):
        self.path, self.line, self.detail = str(path), line, detail
        super().__init__(f"{self.path}:{line}: {detail}")


class HeaderError(InstanceError):
    """Missing or malformed header line."""


class DimensionError(InstanceError):
    """Row count or row width differs from the header, or the scen's size differs from the map."""


class CellCharError(InstanceError):
    """A map cell character MovingAI does not define."""


class ScenLineError(InstanceError):
    """A scen agent line without the 9 fields, with a non-number, or naming another map."""


class OutOfRangeError(InstanceError):
    """A start or goal outside the map."""


class OnObstacleError(InstanceError):
    """A start or goal on an obstacle."""


class DuplicateStartError(InstanceError):
    """Two agents share a start."""


class DuplicateGoalError(InstanceError):
    """Two agents share a goal."""


class UnreachableGoalError(InstanceError):
    """A goal outside its start's connected region."""


# ---------------------------------------------------------------- maps


def parse_map(text: str, path="<map>") -> np.ndarray:
    """(H, W) bool grid, True = obstacle, from the text of a .map file."""
    return np.isin(parse_map_cells(text, path, FREE_CHARS | OBSTACLE_CHARS), sorted(OBSTACLE_CHARS))


def parse_map_cells(text: str, path, allowed) -> np.ndarray:
    """(H, W) array of the cell characters of a .map text; a character not in `allowed` is an error
    (the LoRR maps, sim/lorr.py, allow other letters than MovingAI's)."""
    lines = text.splitlines()

    def header(i: int, key: str) -> str:
        parts = lines[i].split() if i < len(lines) else []
        if len(parts) != (1 if key == "map" else 2) or parts[0] != key:
            want = key if key == "map" else f"{key} <value>"
            got = repr(lines[i]) if i < len(lines) else "end of file"
            raise HeaderError(path, i + 1, f"expected '{want}', got {got}")
        return parts[-1]

    if header(0, "type") != "octile":
        raise HeaderError(path, 1, f"unsupported map type {lines[0].split()[1]!r} (want octile)")
    dims = []
    for i, key in ((1, "height"), (2, "width")):
        value = header(i, key)
        if not value.isdigit() or int(value) < 1:
            raise HeaderError(path, i + 1, f"{key} must be a positive integer, got {value!r}")
        dims.append(int(value))
    height, width = dims
    header(3, "map")

    rows = [ln.rstrip() for ln in lines[4:]]
    while rows and not rows[-1]:
        rows.pop()
    if len(rows) != height:
        # the first missing row, or the first row past the height
        raise DimensionError(path, 5 + min(len(rows), height),
                             f"header says height {height}, found {len(rows)} map rows")
    for r, row in enumerate(rows):
        if len(row) != width:
            raise DimensionError(path, 5 + r, f"row {r} has {len(row)} cells, header says width {width}")
        bad = set(row) - set(allowed)
        if bad:
            c = min(row.index(ch) for ch in bad)
            raise CellCharError(path, 5 + r, f"unknown cell character {row[c]!r} at column {c}")
    return np.array([list(row) for row in rows], dtype="<U1").reshape(height, width)


def _read_text(path) -> str:
    """A file's text; a missing or unreadable file is an InstanceError (line 0)."""
    try:
        return Path(path).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InstanceError(path, 0, f"cannot read: {getattr(e, 'strerror', None) or e}") from None


def read_map(path) -> np.ndarray:
    """(H, W) bool grid, True = obstacle, from a MovingAI .map file."""
    return parse_map(_read_text(path), path)


def format_map(grid: np.ndarray) -> str:
    h, w = grid.shape
    rows = ["".join("@" if cell else "." for cell in row) for row in np.asarray(grid, dtype=bool)]
    return f"type octile\nheight {h}\nwidth {w}\nmap\n" + "".join(r + "\n" for r in rows)


def write_map(path, grid: np.ndarray) -> None:
    Path(path).write_text(format_map(grid))


# ---------------------------------------------------------------- scenarios


@dataclass(frozen=True)
class Scen:
    """A parsed .scen: positions are (row, col); `lines[i]` is agent i's 1-based line number."""

    path: str
    map_name: str
    width: int
    height: int
    starts: np.ndarray
    goals: np.ndarray
    optimal_lengths: np.ndarray
    lines: tuple[int, ...]


def parse_scen(text: str, path="<scen>") -> Scen:
    """Syntax of a .scen file, and ranges against its own width/height columns."""
    lines = text.splitlines()
    head = lines[0].split() if lines else []
    if head not in (["version", "1"], ["version", "1.0"]):
        got = repr(lines[0]) if lines else "end of file"
        raise HeaderError(path, 1, f"expected 'version 1', got {got}")
    map_name, size, rows, nums, lengths = None, None, [], [], []
    for i, raw in enumerate(lines[1:], start=2):
        if not raw.strip():
            continue
        f = raw.split("\t") if "\t" in raw else raw.split()  # tabs allow spaces in a map name
        if len(f) != 9:
            raise ScenLineError(path, i, f"expected 9 fields (bucket map width height sx sy gx gy length), "
                                         f"got {len(f)}")
        try:
            ints = [int(x) for x in (f[0], *f[2:8])]
            length = float(f[8])
        except ValueError:
            raise ScenLineError(path, i, f"non-numeric field in {raw.strip()!r}") from None
        _, width, height, sx, sy, gx, gy = ints
        if map_name is None:
            map_name, size = f[1].strip(), (width, height)
        elif f[1].strip() != map_name:
            raise ScenLineError(path, i, f"map {f[1]!r} differs from {map_name!r} on the first agent line")
        if (width, height) != size:
            raise DimensionError(path, i, f"width/height {width}x{height} differ from "
                                          f"{size[0]}x{size[1]} above")
        for what, x, y in (("start", sx, sy), ("goal", gx, gy)):
            if not (0 <= x < width and 0 <= y < height):
                raise OutOfRangeError(path, i, f"agent {len(nums)} {what} (x={x}, y={y}) outside the "
                                               f"{width}x{height} map")
        nums.append((sy, sx, gy, gx))
        lengths.append(length)
        rows.append(i)
    if not nums:
        raise ScenLineError(path, len(lines) + 1, "no agent lines")
    a = np.array(nums, dtype=np.int64)
    return Scen(str(path), map_name, size[0], size[1], a[:, :2].copy(), a[:, 2:].copy(),
                np.array(lengths, dtype=np.float64), tuple(rows))


def read_scen(path) -> tuple[np.ndarray, np.ndarray, str, np.ndarray]:
    """(starts, goals, map_name, optimal_lengths); starts/goals (N, 2) int64 (row, col)."""
    s = parse_scen(_read_text(path), path)
    return s.starts, s.goals, s.map_name, s.optimal_lengths


def check_agents(grid: np.ndarray, starts: np.ndarray, goals: np.ndarray, path, lines) -> None:
    """Raise the first problem with the agents on this grid; `lines[i]` locates agent i."""
    h, w = grid.shape
    regions = connected_regions(grid)
    seen_start: dict[tuple, int] = {}
    seen_goal: dict[tuple, int] = {}
    for i, (s, g) in enumerate(zip(starts.tolist(), goals.tolist())):
        for what, (r, c) in (("start", s), ("goal", g)):
            if not (0 <= r < h and 0 <= c < w):
                raise OutOfRangeError(path, lines[i], f"agent {i} {what} (x={c}, y={r}) outside the "
                                                      f"{w}x{h} map")
            if grid[r, c]:
                raise OnObstacleError(path, lines[i], f"agent {i} {what} (x={c}, y={r}) is on an obstacle")
        for what, cell, seen, err in (("start", s, seen_start, DuplicateStartError),
                                      ("goal", g, seen_goal, DuplicateGoalError)):
            j = seen.setdefault(tuple(cell), i)
            if j != i:
                raise err(path, lines[i], f"agent {i} {what} (x={cell[1]}, y={cell[0]}) is also agent {j}'s "
                                          f"(line {lines[j]})")
        if regions[s[0], s[1]] != regions[g[0], g[1]]:
            raise UnreachableGoalError(path, lines[i], f"agent {i} goal (x={g[1]}, y={g[0]}) is unreachable "
                                                       f"from its start (x={s[1]}, y={s[0]})")


def load_instance(map_path, scen_path, n_agents: int | None = None) -> Instance:
    """The Instance of a .map and its .scen, using the scen's first `n_agents` agents (all if None)."""
    grid = read_map(map_path)
    s = parse_scen(_read_text(scen_path), scen_path)
    if Path(s.map_name).name != Path(map_path).name:
        raise ScenLineError(scen_path, s.lines[0],
                            f"scen is for map {s.map_name!r}, not {Path(map_path).name!r}")
    if (s.height, s.width) != grid.shape:
        raise DimensionError(scen_path, s.lines[0], f"scen says {s.width}x{s.height} (width x height), "
                                                    f"map {map_path} is {grid.shape[1]}x{grid.shape[0]}")
    n = len(s.starts) if n_agents is None else n_agents
    if not 1 <= n <= len(s.starts):
        raise InputError(f"{scen_path}: asked for {n_agents} agents, the scen has {len(s.starts)}")
    check_agents(grid, s.starts[:n], s.goals[:n], scen_path, s.lines)
    return Instance(grid, s.starts[:n], s.goals[:n], name=str(scen_path),
                    meta={"map": str(map_path), "scen": str(scen_path),
                          "optimal_lengths": s.optimal_lengths[:n]})


# ---------------------------------------------------------------- writing


def optimal_lengths(instance: Instance) -> np.ndarray:
    """(N,) int64 single-agent 4-connected shortest path length start -> goal, ignoring other agents."""
    dist = distance_maps(instance.grid, instance.goals)
    r, c = instance.starts[:, 0], instance.starts[:, 1]
    return dist[np.arange(instance.n_agents), r, c].astype(np.int64)


def format_scen(instance: Instance, map_name: str, path="<scen>") -> str:
    """The .scen text; the agents are validated first (errors name the line agent i would get)."""
    h, w = instance.shape
    check_agents(instance.grid, instance.starts, instance.goals, path, range(2, instance.n_agents + 2))
    lengths = optimal_lengths(instance)
    out = ["version 1\n"]
    rows = zip(instance.starts.tolist(), instance.goals.tolist(), lengths.tolist())
    for (sr, sc), (gr, gc), length in rows:
        out.append(f"0\t{map_name}\t{w}\t{h}\t{sc}\t{sr}\t{gc}\t{gr}\t{length}\n")
    return "".join(out)


def write_scen(path, instance: Instance, map_name: str) -> None:
    """Write the agents of `instance` (validated first) as a .scen that names `map_name`."""
    Path(path).write_text(format_scen(instance, map_name, path))


def save_instance(instance: Instance, directory, stem: str) -> tuple[Path, Path]:
    """Write `<directory>/<stem>.map` and `<stem>.scen`; returns both paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    map_path, scen_path = directory / f"{stem}.map", directory / f"{stem}.scen"
    scen_text = format_scen(instance, map_path.name, scen_path)  # validate before writing anything
    write_map(map_path, instance.grid)
    scen_path.write_text(scen_text)
    return map_path, scen_path


def find_instances(root) -> list[tuple[Path, Path]]:
    """Every (map, scen) pair under `root` (any depth), sorted: `X.scen` goes with `X.map` beside it."""
    return [(scen.with_suffix(".map"), scen) for scen in sorted(Path(root).rglob("*.scen"))]
