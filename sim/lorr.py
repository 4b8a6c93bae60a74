"""League of Robot Runners 2024 lifelong instances (../shared/benchmarks/lorr2024), read strictly.

Files (the 2024 start kit's formats; cells are linear indices = row * width + col):
  INSTANCE.json  {"mapFile", "agentFile", "teamSize", "taskFile", "numTasksReveal", "version"?}
                 file names relative to the .json's folder.
  .map           MovingAI header (`type octile`, `height H`, `width W`, `map`), then H rows:
                 `.` free, `E` endpoint (emitter) and `S` service cell (both free: errands lie
                 on them), `@` and `T` obstacles. Any other character is an error.
  .agents        an optional `# ...` comment line (the kit writes `# version for LoRR 2024`),
                 then the agent count N, then N lines of one start cell each.
  .tasks         an optional comment line, then the task count K, then K lines: a task's errand
                 cells, comma separated, visited in order (at least one).
The instance uses the first teamSize agents of the .agents file. Every problem raises a
LorrError whose message starts with `<file>:<line>:` (the MovingAI parser's style).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.movingai import InstanceError, parse_map_cells

FREE_CHARS = frozenset(".ES")
OBSTACLE_CHARS = frozenset("@T")
KEYS = {"mapFile": str, "agentFile": str, "teamSize": int, "taskFile": str, "numTasksReveal": (int, float)}
KIND = {str: "a string", int: "an integer", (int, float): "a number"}


class LorrError(InstanceError):
    """A bad LoRR instance file; `path` and `line` (1-based) locate the problem."""


@dataclass(frozen=True, eq=False)
class LorrInstance:
    """grid (H, W) bool (True = obstacle), cells (H, W) the map's characters, starts (N, 2) int64
    (row, col), tasks: one (K_i, 2) int64 array of errand cells per task, in file order."""

    name: str
    grid: np.ndarray
    cells: np.ndarray
    starts: np.ndarray
    tasks: tuple
    num_tasks_reveal: float
    team_size: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape

    @property
    def pool_size(self) -> int:
        """How many revealed, unassigned tasks the pool keeps: numTasksReveal x teamSize."""
        return int(round(self.num_tasks_reveal * self.team_size))

    @property
    def endpoints(self) -> np.ndarray:
        """(H, W) bool: the map's endpoint cells `E`."""
        return self.cells == "E"


def parse_lorr_map(text: str, path="<map>") -> tuple[np.ndarray, np.ndarray]:
    """(grid (H, W) bool, cells (H, W) '<U1') of a LoRR .map."""
    try:
        cells = parse_map_cells(text, path, FREE_CHARS | OBSTACLE_CHARS)
    except InstanceError as e:
        raise LorrError(e.path, e.line, e.detail) from None
    return np.isin(cells, sorted(OBSTACLE_CHARS)), cells


def _body(text: str, path, what: str) -> tuple[int, list[tuple[int, str]]]:
    """(count, [(line number, text)]) of an .agents / .tasks file: comment line, count, lines."""
    lines = [(i, ln.strip()) for i, ln in enumerate(text.splitlines(), start=1)]
    while lines and not lines[-1][1]:
        lines.pop()
    k = 1 if lines and lines[0][1].startswith("#") else 0
    if k >= len(lines):
        raise LorrError(path, k + 1, f"expected the {what} count, got end of file")
    i, head = lines[k]
    if not head.isdigit():
        raise LorrError(path, i, f"expected the {what} count (an integer >= 0), got {head!r}")
    body = lines[k + 1:]
    if len(body) != int(head):
        raise LorrError(path, body[-1][0] if len(body) > int(head) else (body[-1][0] + 1 if body else i + 1),
                        f"header says {head} {what}s, found {len(body)} lines")
    return int(head), body


def _cell(token: str, grid: np.ndarray, path, line: int, what: str) -> tuple[int, int]:
    h, w = grid.shape
    if not token.isdigit():
        raise LorrError(path, line, f"{what}: expected a cell index (an integer >= 0), got {token!r}")
    v = int(token)
    if v >= h * w:
        raise LorrError(path, line, f"{what}: cell {v} outside the {w}x{h} map (cells 0..{h * w - 1})")
    r, c = divmod(v, w)
    if grid[r, c]:
        raise LorrError(path, line, f"{what}: cell {v} (row {r}, col {c}) is an obstacle")
    return r, c


def parse_agents(text: str, grid: np.ndarray, path="<agents>") -> np.ndarray:
    """(N, 2) int64 start cells (row, col); starts must be free and distinct."""
    _, body = _body(text, path, "agent")
    out, seen = [], {}
    for a, (i, ln) in enumerate(body):
        cell = _cell(ln, grid, path, i, f"agent {a}")
        if cell in seen:
            raise LorrError(path, i, f"agent {a} starts on cell {ln}, as agent {seen[cell]} does")
        seen[cell] = a
        out.append(cell)
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def parse_tasks(text: str, grid: np.ndarray, path="<tasks>") -> tuple:
    """One (K, 2) int64 array of errand cells (row, col) per task, in file order."""
    _, body = _body(text, path, "task")
    out = []
    for t, (i, ln) in enumerate(body):
        errands = [_cell(tok.strip(), grid, path, i, f"task {t}") for tok in ln.split(",")]
        out.append(np.array(errands, dtype=np.int64))
    return tuple(out)


def load_lorr(json_path, n_agents: int | None = None) -> LorrInstance:
    """The instance of a LoRR .json (its first `n_agents` agents if given, else teamSize)."""
    json_path = Path(json_path)
    try:
        text = json_path.read_text()
    except OSError as e:
        raise FileNotFoundError(f"{json_path}: {e.strerror}") from None
    try:
        spec = json.loads(text)
    except json.JSONDecodeError as e:
        raise LorrError(json_path, e.lineno, f"not JSON: {e.msg}") from None
    if not isinstance(spec, dict):
        raise LorrError(json_path, 1, "expected a JSON object")
    for key, typ in KEYS.items():
        if key not in spec:
            raise LorrError(json_path, 1, f"missing key {key!r}")
        v = spec[key]
        if isinstance(v, bool) or not isinstance(v, typ):
            raise LorrError(json_path, 1, f"{key} must be {KIND[typ]}, got {v!r}")
    if spec["teamSize"] < 1 or not spec["numTasksReveal"] > 0:
        raise LorrError(json_path, 1, f"teamSize must be >= 1 and numTasksReveal > 0, got {spec['teamSize']}, "
                                      f"{spec['numTasksReveal']}")

    def read(key):
        p = json_path.parent / spec[key]
        if not p.is_file():
            raise FileNotFoundError(f"{json_path}: {key} {p} not found")
        return p, p.read_text()

    map_path, map_text = read("mapFile")
    grid, cells = parse_lorr_map(map_text, map_path)
    agents_path, agents_text = read("agentFile")
    starts = parse_agents(agents_text, grid, agents_path)
    team = spec["teamSize"] if n_agents is None else int(n_agents)
    if not 1 <= team <= len(starts):
        raise ValueError(f"{json_path}: asked for {team} agents, {agents_path} has {len(starts)}")
    tasks_path, tasks_text = read("taskFile")
    tasks = parse_tasks(tasks_text, grid, tasks_path)
    if not tasks:
        raise LorrError(tasks_path, 1, "no tasks")
    return LorrInstance(str(json_path), grid, cells, starts[:team], tasks, float(spec["numTasksReveal"]), team)
