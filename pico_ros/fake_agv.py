"""A simulated AGV on its own clock, the motion model behind `pico-fake-agv` (no rclpy here).

It implements the bridge contract (pico_msgs_py.bridge) for one robot: idle on a cell, it takes
the next cell to drive to (`command`), refuses a cell that is not its own or a 4-neighbour, an
obstacle or off the map (`refusal`), a command while busy or with a tick behind its own; it then
drives there in `move_s` seconds (plus a seeded jitter) and, with probability `stall_prob` per
move, stops once on the way for up to `stall_max_s` seconds (with probability `fault_prob` it stops
there for good instead: fault, holding both cells, refusing every command). Time is the caller's clock
says (`now`, seconds); the node calls `advance(now)` on a timer and publishes what it reports.

Per move the model draws four numbers from its Generator, whatever happens, so a robot's moves
depend on the seed and its id alone (default_rng([seed, id])): the jitter, whether it stalls,
where on the way (a fraction of the move) and for how long.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from pico_msgs_py.bridge import FAULT, IDLE, MOVING, STALLED, AgvPose, ExecState, refusal
from pico_msgs_py.grid import GridFrame


DEFECTS = ("", "off_centre", "frame")


class FakeAgvError(ValueError):
    """A configuration the fake AGV cannot run with."""


@dataclass(frozen=True)
class FakeAgvConfig:
    id: int = 0
    row: int = 0                 # the start cell
    col: int = 0
    move_s: float = 1.0          # seconds per move
    jitter_s: float = 0.0        # a move takes move_s + jitter_s * U(-1, 1) (at least move_s / 10)
    stall_prob: float = 0.0      # per move: the chance it stops once on the way
    stall_max_s: float = 2.0     # for U(0, 1] * stall_max_s seconds
    fault_prob: float = 0.0      # per move: the chance it stops on the way for good (state fault)
    seed: int = 0

    def __post_init__(self):
        if self.id < 0 or self.row < 0 or self.col < 0:
            raise FakeAgvError(f"id, row and col must be >= 0, got {self.id}, {self.row}, {self.col}")
        for k in ("move_s", "jitter_s", "stall_max_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise FakeAgvError(f"{k} must be finite and >= 0, got {v}")
        if self.move_s <= 0:
            raise FakeAgvError(f"move_s must be > 0, got {self.move_s}")
        if not (0.0 <= self.stall_prob and 0.0 <= self.fault_prob and self.stall_prob + self.fault_prob <= 1.0):
            raise FakeAgvError(f"stall_prob and fault_prob must be >= 0 with a sum <= 1, got {self.stall_prob}, "
                               f"{self.fault_prob}")


@dataclass(frozen=True)
class NodeConfig(FakeAgvConfig):
    """The `pico-fake-agv` node's parameters: the robot's, and how it meets ROS."""

    pose_rate_hz: float = 10.0   # poses (and the motion model's clock) per second
    map_file: str = ""           # a MovingAI .map instead of /map
    scen: str = ""               # a MovingAI .scen: the start cell is agent <id>'s (row, col unused)
    resolution: float = 1.0      # metres per cell, with map_file
    fleet_key_file: str = ""     # pico_msgs_py.auth; empty: $PICO_FLEET_KEY_FILE, else none
    defect: str = ""             # "", "off_centre" (poses 0.3 cells east), "frame" (frame_id "odom")

    def __post_init__(self):
        super().__post_init__()
        if not 0.5 <= self.pose_rate_hz <= 100:
            raise FakeAgvError(f"pose_rate_hz must be in 0.5..100, got {self.pose_rate_hz}")
        if self.defect not in DEFECTS:
            raise FakeAgvError(f"defect must be one of {DEFECTS}, got {self.defect!r}")

    def started(self) -> "NodeConfig":
        """With `scen`: the start cell of agent <id> in it (InstanceError for a bad file)."""
        if not self.scen:
            return self
        from sim.movingai import read_scen

        starts = read_scen(self.scen)[0]
        if self.id >= len(starts):
            raise FakeAgvError(f"{self.scen} has {len(starts)} agents, no agent {self.id}")
        return dataclasses.replace(self, row=int(starts[self.id, 0]), col=int(starts[self.id, 1]))


@dataclass(frozen=True)
class Move:
    """One move from `cell` to `dest`, begun at `start`: it drives `duration` seconds in all and
    stands still for `stall_s` seconds once it has covered the fraction `stall_at` of the way (for
    good, in fault, when `fault`)."""

    cell: tuple[int, int]
    dest: tuple[int, int]
    tick: int
    start: float
    duration: float
    stall_at: float
    stall_s: float
    fault: bool = False

    @property
    def end(self) -> float:
        return self.start + self.duration + self.stall_s

    def at(self, now: float) -> tuple[str, float]:
        """(state, fraction of the way covered) at `now` (before `end`)."""
        e = max(0.0, now - self.start)
        drive_before = self.duration * self.stall_at
        if e < drive_before:
            return MOVING, e / self.duration
        if self.fault and e >= drive_before:
            return FAULT, self.stall_at
        if e < drive_before + self.stall_s:
            return STALLED, self.stall_at
        return MOVING, min(1.0, (e - self.stall_s) / self.duration)


class FakeAgv:
    """One robot: `command(tick, target, now)`, `advance(now)`, `state(now)`, `pose(now, frame)`."""

    def __init__(self, cfg: FakeAgvConfig, grid: np.ndarray):
        grid = np.asarray(grid, dtype=bool)
        h, w = grid.shape
        if not (cfg.row < h and cfg.col < w) or grid[cfg.row, cfg.col]:
            raise FakeAgvError(f"start cell ({cfg.row}, {cfg.col}) is not a free cell of the {h}x{w} map")
        self.cfg, self.grid = cfg, grid
        self.rng = np.random.default_rng([cfg.seed, cfg.id])
        self.cell = (cfg.row, cfg.col)
        self.tick = 0              # idle: the lowest tick of the next command it takes
        self.move: Move | None = None
        self.refused = 0
        self.why = "none"
        self.yaw = 0.0             # heading of the last move (x east, y north)
        self.moves = 0             # moves finished
        self.arrivals: list[tuple[tuple[int, int], float]] = []  # (cell, time) of each arrival

    # --- what it is doing ----------------------------------------------------------------------

    def state(self, now: float) -> ExecState:
        """The execution state at `now` (pico.exec/1), stamped `now`."""
        self.advance(now)
        kind = IDLE if self.move is None else self.move.at(now)[0]
        sec = int(math.floor(now))
        nsec = min(int(round((now - sec) * 1e9)), 10**9 - 1)
        dest = self.move.dest if self.move is not None else self.cell
        tick = self.move.tick if self.move is not None else self.tick
        return ExecState(self.cfg.id, tick, kind, *self.cell, *dest, sec, nsec, self.refused, self.why)

    def position(self, now: float) -> tuple[float, float]:
        """(row, col) as floats: the cell when idle, on the segment to dest while moving or stalled."""
        self.advance(now)
        if self.move is None:
            return float(self.cell[0]), float(self.cell[1])
        _, f = self.move.at(now)
        (r0, c0), (r1, c1) = self.move.cell, self.move.dest
        return r0 + f * (r1 - r0), c0 + f * (c1 - c0)

    def pose(self, now: float, frame: GridFrame) -> AgvPose:
        """The pose at `now` in the map frame, heading along the last move."""
        r, c = self.position(now)
        return AgvPose.at(frame, r, c, self.yaw, now)

    # --- what it is told ------------------------------------------------------------------------

    def command(self, tick: int, target: tuple[int, int], now: float) -> str:
        """Take (or refuse) the command of `tick` to drive to `target`; returns the refusal
        reason ("none": taken). A stay (target = its cell) is done at once: tick + 1."""
        self.advance(now)
        why = "none"
        if self.move is not None:
            why = "busy"
        elif tick < self.tick:
            why = "stale"
        else:
            why = refusal(self.grid, self.cell, (int(target[0]), int(target[1])))
        if why != "none":
            self.refused += 1
            self.why = why
            return why
        target = (int(target[0]), int(target[1]))
        if target == self.cell:
            self.tick = tick + 1
            return why
        cfg = self.cfg
        u = self.rng.random(4)  # jitter, stall?, where, how long: drawn for every move
        duration = float(max(cfg.move_s / 10, cfg.move_s + cfg.jitter_s * (2 * u[0] - 1)))
        stalls = u[1] < cfg.stall_prob
        fault = not stalls and u[1] < cfg.stall_prob + cfg.fault_prob
        stall_s = float((1.0 - u[3]) * cfg.stall_max_s) if stalls else math.inf if fault else 0.0  # (0, max]
        self.move = Move(self.cell, target, tick, now, duration, float(u[2]) if stalls or fault else 0.0, stall_s,
                         fault)
        self.yaw = math.atan2(self.cell[0] - target[0], target[1] - self.cell[1])  # north (row - 1) is +y
        return why

    def advance(self, now: float) -> bool:
        """Bring the robot to `now`; True when it arrived (its move ended)."""
        m = self.move
        if m is None or now < m.end:
            return False
        self.cell, self.tick, self.move = m.dest, m.tick + 1, None
        self.moves += 1
        self.arrivals.append((self.cell, m.end))
        return True
