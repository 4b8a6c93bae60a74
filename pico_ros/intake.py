"""What a receiver takes of the inputs that set its state (ticks, the episode's map, its goal):
the rules that keep one forged or stray message from poisoning it, without rclpy.

  ticks  an observation moves the agent's tick forward by at most TICK_WINDOW (a later one is
         "future"; an older or equal one "stale"); one forged tick cannot silence the agent:
         RESYNC_AFTER dropped observations in a row of consecutive ticks (t, t+1, t+2: the real
         sim's clock, one observation per tick) bring it to them, behind or ahead.
  maps   a run's maps all have one size: once one is held, another size is "shape" and the held
         map stays; a map older than the newest held is "stale", one of a tick already held is a
         "duplicate" (the first one stays), one far ahead of the process's tick "future".
  goals  a goal older than the held one is "stale", one far ahead "future"; the first goal of a
         stamp stays ("duplicate").
  behind a message of a tick the receiver has passed is "late" up to LATE_TICKS behind (a slow
         sender, host or link) and "stale" beyond (a replay, or a sender that lost the clock).
Unauthenticated inputs (the map and goals are standard ROS types without a seal) can still be
forged well-formed before the real ones: see README "Authentication".
"""
from __future__ import annotations

TICK_WINDOW = 64   # ticks an input may be ahead of the receiver's (an agent frozen for a while catches up)
RESYNC_AFTER = 3   # dropped observations of consecutive ticks in a row that the agent then follows
LATE_TICKS = 4     # ticks behind the receiver's that a dropped message still counts as late


class TickGate:
    """An agent's observation clock: check(tick) -> None (take it) or the drop reason."""

    def __init__(self):
        self.tick = -1
        self.run: list[int] = []  # the dropped observations' ticks, while each is the previous + 1
        self.resyncs = 0

    def check(self, tick: int) -> str | None:
        if self.tick < 0 or self.tick < tick <= self.tick + TICK_WINDOW:
            self.run = []
            return None
        self.run = self.run + [tick] if self.run and tick == self.run[-1] + 1 else [tick]
        if len(self.run) >= RESYNC_AFTER:  # our tick came from a forgery: follow the sim's clock
            self.run, self.resyncs = [], self.resyncs + 1
            return None
        return "future" if tick > self.tick else "stale"

    def take(self, tick: int) -> None:
        self.tick = tick


def behind(tick: int, now: int) -> str:
    """Why a message of `tick`, older than the receiver's tick `now`, is dropped: late or stale."""
    return "late" if tick >= now - LATE_TICKS else "stale"


def ahead(tick: int, now: int) -> bool:
    """`tick` is further ahead of the receiver's `now` than TICK_WINDOW (now < 0: not started)."""
    return now >= 0 and tick > now + TICK_WINDOW


class MapBook:
    """The episodes' maps a process holds, by the tick each was published at (its episode's first)."""

    def __init__(self, keep: int = 4):
        self.keep = keep
        self.maps: dict[int, object] = {}
        self.shape: tuple[int, int] | None = None

    def offer(self, tick: int, grid, now: int = -1) -> str | None:
        """Take `grid` (an (H, W) array) published at `tick`, or say why not; `now`: the process's tick."""
        if self.shape is not None and tuple(grid.shape) != self.shape:
            return "shape"
        if ahead(tick, now):
            return "future"
        if tick in self.maps:
            return "duplicate"
        if self.maps and tick < max(self.maps):
            return "stale"
        self.maps[tick] = grid
        self.shape = tuple(grid.shape)
        for old in sorted(self.maps)[:-self.keep]:
            del self.maps[old]
        return None

    def at(self, tick: int, floor: int = -1):
        """The map in force at `tick` of an episode that began after tick `floor` (None: not here)."""
        got = [t for t in self.maps if floor < t <= tick]
        return self.maps[max(got)] if got else None


def goal_outcome(stamp: int, held_stamp: int | None, now: int) -> str | None:
    """A goal stamped `stamp` against the one held (stamped `held_stamp`): None to take it."""
    if ahead(stamp, now):
        return "future"
    if held_stamp is not None and stamp < held_stamp:
        return "stale"
    if held_stamp is not None and stamp == held_stamp:
        return "duplicate"
    return None
