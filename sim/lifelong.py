"""Lifelong operation: agents get their next errand on arrival, for a fixed number of steps.

`TaskBoard` is the task system, apart from how agents move; `LifelongEnv` is a one-episode
BatchEnv (B = 1, the same step rules and collision counts) whose goals are its board's, stepped
once per step (without a global tick, sim.async_exec and the ROS monitor call
`TaskBoard.arrived` at each arrival instead). After every step, each agent standing on its
current errand has finished it (at most one errand per agent per step; a task is finished at its
last errand and the agent is free);
then tasks are revealed in stream order until the revealed, unfinished tasks number the stream's
pool size (reveal="ongoing", the LoRR 2024 start kit's rule: held tasks count; "unassigned":
until the pool of unassigned ones does), and the assigner (sim.tasks) gives pool tasks to the
free agents, at most `max_working` x the map's free cells of them holding tasks at once (0: no
cap; while the room is short, the free agents on the cells with the fewest free neighbours are
offered tasks first, ties in id order). An agent's goal is its current errand or, while it has
no task, the cell it stands on now: an idle agent pushed aside stays where it went instead of
coming back (docs/lifelong.md, "More robots than the floor carries"). With `swap_tasks`, a
blocked agent then trades its task with a 4-neighbour when that brings the pair nearer their errands
(`task_swaps`, TSWAP's target swaps; a task is traded only before its first errand is reached, the
LoRR rule for reassignment). With `redispatch`, before any trade, a blocked agent whose task is
still unstarted hands it to the idle agent nearest its first errand anywhere on the floor, when
that one is at least REDISPATCH_MARGIN steps nearer (`redispatches`; idle agents exist under the
cap). Planners see the new goals in env.goals at their next act
(models.policy.PicoPolicy and sim.pibt.PibtPolicy follow them).

Metrics of a run (`record()`): tasks_finished, errands_finished, throughput (tasks finished per
step), mean_task_latency (steps from assignment to the last errand, finished tasks),
longest_wait (the most consecutive steps any agent with a task stood still off its errand),
longest_errand (the most steps any errand was an agent's goal before it was reached, the open
ones at the end included: a livelock shows here), and the usual CA, CO, OOB, CR, TM, moves.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from .distance import DistanceCache
from .env import BatchEnv
from .instance import Instance


# What the stream's pool size counts: "ongoing", the revealed tasks not finished yet, held ones
# included (the LoRR 2024 start kit's TaskManager::reveal_tasks), or "unassigned", the pool alone.
REVEAL = ("ongoing", "unassigned")
# How much nearer the idle agent must be. Measured in session 16 (docs/lifelong.md): 1 ties 2,
# 3 loses 5-9 % on the validation suites.
REDISPATCH_MARGIN = 2
MAX_WORKING_HELP = ("at most F x the map's free cells of agents hold a task at once; the others idle, "
                    "yielding to the working ones (0: no cap; 0.3 with --redispatch --swap-tasks was best over "
                    "three suites of crowded warehouse floors; its worth depends on the floor: docs/lifelong.md)")
SWAP_TASKS_HELP = ("a working agent that stood still trades its task with a 4-neighbour, idle or working, when "
                   "that shortens the pair's summed BFS distance to their errands (only tasks whose first errand "
                   "is still ahead; TSWAP's target swaps: docs/lifelong.md)")
REDISPATCH_HELP = ("a working agent that stood still hands its unstarted task to the idle agent nearest its first "
                   f"errand anywhere, if that one is >= {REDISPATCH_MARGIN} steps nearer, before any trade (idle "
                   "agents exist under --max-working; docs/lifelong.md)")


def free_neighbours(grid: np.ndarray) -> np.ndarray:
    """(H, W) int: how many of each cell's 4 neighbours are free cells of the map."""
    from .actions import DELTAS

    free = np.pad(~np.asarray(grid, dtype=bool), 1)
    h, w = free.shape[0] - 2, free.shape[1] - 2
    return sum(free[1 + dr:1 + dr + h, 1 + dc:1 + dc + w].astype(np.int64) for dr, dc in DELTAS[1:].tolist())


def task_swaps(pos: np.ndarray, goals: np.ndarray, tradable: np.ndarray, idle: np.ndarray, stood: np.ndarray,
               dist: DistanceCache) -> list[tuple[int, int]]:
    """The task trades of one step, as (a, b) pairs in the order made: in id order, each agent `a`
    that is `tradable` (its task's first errand is ahead) and `stood` still this step looks at its
    4-neighbours `b` not traded yet this step: an `idle` b gains d(a, g_a) - d(b, g_a) by taking
    a's task (a goes idle); a tradable b gains d(a, g_a) + d(b, g_b) - d(a, g_b) - d(b, g_a) by
    swapping. The neighbour of the largest positive gain is taken (ties: the action order of
    sim.actions), so every trade strictly shortens the pair's summed distance.
    pos, goals (N, 2); tradable, idle, stood (N,) bool; dist: BFS distances on the map."""
    from .actions import DELTAS

    pos = np.asarray(pos, dtype=np.int64)
    occupant = {(int(r), int(c)): i for i, (r, c) in enumerate(pos.tolist())}
    traded = np.zeros(len(pos), dtype=bool)
    pairs = []
    for a in np.flatnonzero(tradable & stood).tolist():
        if traded[a]:
            continue
        to_a = dist.get(goals[a][None])[0]
        here = int(to_a[pos[a, 0], pos[a, 1]])
        best, best_gain = -1, 0
        for dr, dc in DELTAS[1:].tolist():
            b = occupant.get((int(pos[a, 0]) + dr, int(pos[a, 1]) + dc))
            if b is None or traded[b] or not (idle[b] or tradable[b]):
                continue
            gain = here - int(to_a[pos[b, 0], pos[b, 1]])
            if not idle[b]:
                to_b = dist.get(goals[b][None])[0]
                gain += int(to_b[pos[b, 0], pos[b, 1]]) - int(to_b[pos[a, 0], pos[a, 1]])
            if gain > best_gain:
                best, best_gain = b, gain
        if best >= 0:
            traded[a] = traded[best] = True
            pairs.append((a, best))
    return pairs


def redispatches(pos: np.ndarray, goals: np.ndarray, blocked: np.ndarray, idle: np.ndarray,
                 dist: DistanceCache, margin: int = REDISPATCH_MARGIN) -> list[tuple[int, int]]:
    """The task handovers of one step, as (a, b) pairs in the order made: in id order, each
    `blocked` agent a (it stood still, its task unstarted) hands its task to the idle agent b
    nearest its goal by BFS (ties: the lowest id) if d(b, g_a) + margin <= d(a, g_a); a is idle
    from then on and b is not, so later agents in the loop see the updated idle set.
    pos, goals (N, 2); blocked, idle (N,) bool; dist: BFS distances on the map."""
    pos = np.asarray(pos, dtype=np.int64)
    idle = np.asarray(idle, dtype=bool).copy()
    pairs = []
    for a in np.flatnonzero(blocked).tolist():
        free = np.flatnonzero(idle)
        if not len(free):
            break
        to_a = dist.get(goals[a][None])[0]
        here = int(to_a[pos[a, 0], pos[a, 1]])
        d = to_a[pos[free, 0], pos[free, 1]].astype(np.int64)
        d = np.where(d < 0, to_a.size + margin, d)  # an idle agent that cannot reach it: never nearer
        k = int(np.argmin(d))
        if here >= 0 and d[k] + margin <= here:
            b = int(free[k])
            idle[a], idle[b] = True, False
            pairs.append((a, b))
    return pairs


@dataclass(frozen=True)
class TaskRules:
    """What the floor does beyond its assigner (the `pico eval/run --lifelong` flags and the sim
    node's ROS parameters of the same names): a cap on the agents holding tasks, trades between
    neighbours, handovers to idle agents anywhere."""
    max_working: float = 0.0
    swap_tasks: bool = False
    redispatch: bool = False

    def __post_init__(self):
        object.__setattr__(self, "max_working", check_max_working(self.max_working))
        object.__setattr__(self, "swap_tasks", bool(self.swap_tasks))
        object.__setattr__(self, "redispatch", bool(self.redispatch))

    def any(self) -> bool:
        return bool(self.max_working or self.swap_tasks or self.redispatch)

    def record(self) -> dict:
        return asdict(self)

    def note(self) -> str:
        """A warning for a combination that does less than its flags suggest ("" if none)."""
        if self.redispatch and not self.max_working:
            return ("--redispatch without --max-working: no agent is idle while the pool has tasks, so "
                    "handovers happen only when it runs dry")
        return ""


def add_task_rule_args(g) -> None:
    """The TaskRules flags of `pico eval --lifelong` and `pico run --lifelong` (an argparse group)."""
    g.add_argument("--max-working", type=float, default=0.0, metavar="F", help=MAX_WORKING_HELP)
    g.add_argument("--swap-tasks", action="store_true", help=SWAP_TASKS_HELP)
    g.add_argument("--redispatch", action="store_true", help=REDISPATCH_HELP)


def task_rules_from_args(args) -> TaskRules:
    """TaskRules of the flags; ValueError for a bad --max-working."""
    return TaskRules(args.max_working, args.swap_tasks, args.redispatch)


def check_max_working(f) -> float:
    """max_working as a float; ValueError unless it is a number from 0 to 1 (NaN is not)."""
    if isinstance(f, bool) or not isinstance(f, (int, float, np.integer, np.floating)) or not 0 <= f <= 1:
        raise ValueError(f"max_working must be a number from 0 to 1 (a fraction of the free cells), got {f!r}")
    return float(f)


def working_cap(max_working, grid: np.ndarray, n_agents: int) -> int:
    """How many agents may hold a task at once: max_working x the free cells (at least 1), or
    every agent when max_working is 0."""
    f = check_max_working(max_working)
    if f == 0:
        return int(n_agents)
    return max(1, int(round(f * int((~np.asarray(grid, dtype=bool)).sum()))))


class TaskBoard:
    """The task system of a lifelong run, apart from how its agents move (module docstring): the
    stream, the pool, the assigner, the cap and each agent's task, errand and goal, with the
    counts of record(). LifelongEnv drives it once per step; the asynchronous world
    (sim.async_exec) and the ROS monitor drive it at each arrival. Times `t` are steps (move
    durations in asynchronous runs)."""

    def __init__(self, grid: np.ndarray, n_agents: int, stream, assigner, reveal: str = "ongoing",
                 tasks: TaskRules = TaskRules()):
        if reveal not in REVEAL:
            raise ValueError(f"unknown reveal rule {reveal!r}; choose from {REVEAL}")
        self.stream, self.assigner, self.reveal, self.tasks = stream, assigner, reveal, tasks
        self.dist = DistanceCache(grid)
        self.cap = working_cap(tasks.max_working, grid, n_agents)
        self.exits = free_neighbours(grid)  # who gets the room under the cap: the narrowest cells first
        self.n = int(n_agents)

    def reset(self, pos: np.ndarray, goals: np.ndarray | None = None) -> None:
        """A new run from `pos` (N, 2); goals: the (N, 2) array the board writes the agents' goals
        into (LifelongEnv passes its env.goals[0]; None: a new one); then the first assignment."""
        n = self.n
        self.goals = np.array(pos, dtype=np.int64) if goals is None else goals
        self.goals[:] = pos
        self.task = np.full(n, -1, dtype=np.int64)  # the task each agent holds (-1: free)
        self.errand = np.zeros(n, dtype=np.int64)  # index of its current errand in that task
        self.assigned_at = np.zeros(n, dtype=np.int64)
        self.goal_since = np.zeros(n, dtype=np.int64)  # when its current errand became its goal
        self.wait = np.zeros(n, dtype=np.int64)
        self.progress = np.zeros(n)  # without a global tick: when each agent last arrived or got a task
        self.errands: dict[int, np.ndarray] = {}  # task id -> errands, for held tasks
        self.pool: dict[int, np.ndarray] = {}
        self.tasks_finished = self.errands_finished = self.trades = self.handovers = 0
        self.latencies: list[int] = []
        self.longest_wait = self.longest_errand = 0
        self.log: list[tuple] = []  # (t, agent, task, errand index) of every errand reached
        self.refill_and_assign(pos, 0)

    def reached(self, agents, t: int) -> None:
        """Each of `agents` (holding a task) stands on its errand at time t: on to the next one, or
        the task is finished and the agent is free."""
        for a in agents:
            a = int(a)
            k = int(self.task[a])
            self.errands_finished += 1
            self.log.append((t, a, k, int(self.errand[a])))
            self.longest_errand = max(self.longest_errand, t - int(self.goal_since[a]))
            self.errand[a] += 1
            self.goal_since[a] = t
            if self.errand[a] == len(self.errands[k]):
                self.tasks_finished += 1
                self.latencies.append(t - int(self.assigned_at[a]))
                del self.errands[k]
                self.task[a] = -1
            else:
                self.goals[a] = self.errands[k][self.errand[a]]

    def step(self, before: np.ndarray, pos: np.ndarray, t: int) -> None:
        """After a step from `before` to `pos` (N, 2), at time t: errands reached, waits counted, idle
        agents' goals where they stand, new tasks, then the handovers and trades of TaskRules."""
        has = self.task >= 0
        on = has & (pos == self.goals).all(-1)
        still = has & ~on & (pos == before).all(-1)
        self.wait = np.where(still, self.wait + 1, 0)
        self.longest_wait = max(self.longest_wait, int(self.wait.max(initial=0)))
        self.reached(np.flatnonzero(on), t)
        self.idle_where_they_stand(pos)
        self.refill_and_assign(pos, t)
        # handovers first: with trades first a task would hop one idle neighbour a step instead
        # of going to the nearest idle agent (session 16: docs/lifelong.md)
        if self.tasks.redispatch:
            self._redispatch(pos, still)
        if self.tasks.swap_tasks:
            self._trade(pos, still)

    def arrived(self, agent: int | None, pos: np.ndarray, resting: np.ndarray, t: float) -> np.ndarray:
        """Execution without a global tick: `agent` has just arrived at pos[agent] at time t (move
        durations; the task times are its whole part); None: no one, the board settles only (at
        the start). pos (N, 2): where every agent stands or is leaving; resting (N,) bool: those
        standing still. Every resting agent that holds a task and stands on its errand has done it
        (an errand handed to an agent on its cell is done at once, as the lock-step board finds it
        at the next step); idle agents' goals follow them; free agents get pool tasks; until no
        errand is left to do where someone rests. A wait here is the time an agent with a task
        goes without arriving anywhere. -> the agents whose goal changed."""
        if agent is not None:
            if self.task[agent] >= 0:
                self.longest_wait = max(self.longest_wait, int(t - self.progress[agent]))
            self.progress[agent] = t
        before = self.goals.copy()
        while True:
            on = np.flatnonzero(resting & (self.task >= 0) & (self.goals == pos).all(-1))
            self.reached(on, int(t))
            self.progress[on] = t
            self.idle_where_they_stand(pos)
            self.progress[self.refill_and_assign(pos, int(t))] = t
            if not (resting & (self.task >= 0) & (self.goals == pos).all(-1)).any():
                return np.flatnonzero((self.goals != before).any(-1))

    def stood(self, agent: int, pos: np.ndarray, resting: np.ndarray, t: float) -> np.ndarray:
        """Execution without a global tick: `agent`, resting at pos[agent], stayed where it was
        for its last decision (it chose to stay, or its claim was withdrawn), at time t. If it
        holds a task off its errand, the TaskRules' handover and trade act for it alone, as they
        do for an agent that stood still in a lock-step step; then the board settles as at an
        arrival (`arrived`: a task handed to an agent resting on its errand is done at once).
        pos (N, 2), resting (N,): as for `arrived`. -> the agents whose goal changed."""
        if self.task[agent] < 0 or (pos[agent] == self.goals[agent]).all():
            return np.zeros(0, dtype=np.int64)
        one = np.zeros(self.n, dtype=bool)
        one[agent] = True
        before = self.goals.copy()
        if self.tasks.redispatch:  # first, as in step (an agent that handed its task on is idle: no trade)
            self._redispatch(pos, one)
        if self.tasks.swap_tasks:
            self._trade(pos, one)
        changed = np.flatnonzero((self.goals != before).any(-1))
        if not len(changed):
            return changed
        self.progress[changed] = t  # the new holder's wait starts now
        return np.union1d(changed, self.arrived(None, pos, resting, t))

    def idle_where_they_stand(self, pos: np.ndarray) -> None:
        """An idle agent's goal is where it stands: pushed aside, it stays there."""
        idle = self.task < 0
        self.goals[idle] = pos[idle]

    def _hand_over(self, a: int, b: int, pos: np.ndarray):
        """Agents a and b exchange their tasks (either may have none): each task moves with its
        errand goal, assignment step and errand age (so a task passed round in a livelock still
        shows in longest_errand); an agent left without one goes idle where it stands; both
        agents' waits start again."""
        pair = [a, b]
        for arr in (self.task, self.assigned_at, self.goal_since):
            arr[pair] = arr[[b, a]]
        self.goals[pair] = self.goals[[b, a]]
        self.errand[pair] = 0
        self.wait[pair] = 0
        for i in pair:
            if self.task[i] < 0:
                self.goals[i] = pos[i]

    def _trade(self, pos: np.ndarray, stood: np.ndarray):
        """Make the trades of task_swaps."""
        tradable = (self.task >= 0) & (self.errand == 0)
        for a, b in task_swaps(pos, self.goals, tradable, self.task < 0, stood, self.dist):
            self._hand_over(a, b, pos)
            self.trades += 1

    def _redispatch(self, pos: np.ndarray, stood: np.ndarray):
        """Make the handovers of redispatches."""
        blocked = stood & (self.task >= 0) & (self.errand == 0)
        for a, b in redispatches(pos, self.goals, blocked, self.task < 0, self.dist):
            self._hand_over(a, b, pos)
            self.handovers += 1

    def refill_and_assign(self, pos: np.ndarray, t: int) -> np.ndarray:
        """Reveal tasks up to the pool size, then give pool tasks to free agents under the cap ->
        the agents that got one."""
        held = len(self.errands) if self.reveal == "ongoing" else 0
        while len(self.pool) + held < self.stream.pool_size:
            nxt = self.stream.next()
            if nxt is None:
                break
            self.pool[nxt[0]] = nxt[1]
        free = np.flatnonzero(self.task < 0)
        room = max(0, self.cap - (len(self.task) - len(free)))
        if room < len(free):
            # the idle agents that block the most (on cells with the fewest free neighbours, i.e.
            # in corridors) are offered tasks first, so they leave; ties in id order
            p = pos[free]
            free = np.sort(free[np.argsort(self.exits[p[:, 0], p[:, 1]], kind="stable")[:room]])
        if not len(free) or not self.pool:
            return np.zeros(0, dtype=np.int64)
        got = self.assigner.assign(free, pos, self.pool, self.dist)
        for a, k in sorted(got.items()):
            if self.task[a] >= 0 or k not in self.pool:
                raise ValueError(f"assigner {type(self.assigner).__name__}: task {k} for agent {a} is not "
                                 "a pool task for a free agent")
            self.errands[k] = self.pool.pop(k)
            self.task[a], self.errand[a], self.assigned_at[a], self.goal_since[a] = k, 0, t, t
            self.goals[a] = self.errands[k][0]
        return np.array(sorted(got), dtype=np.int64)

    def describe(self) -> dict:
        """What this board runs, for a results cell: assigner, pool size, reveal rule, TaskRules, cap."""
        return {"assigner": type(self.assigner).name, "pool": self.stream.pool_size, "reveal": self.reveal,
                **self.tasks.record(), "working_cap": self.cap}

    def record(self, t: int, by_arrivals: bool = False) -> dict:
        """The task metrics at time t (module docstring); by_arrivals: the waits of `arrived`, the
        open ones at t included."""
        steps = max(t, 1)
        has = self.task >= 0
        open_ages = t - self.goal_since[has]
        wait = self.longest_wait
        if by_arrivals:
            wait = max(wait, int((t - self.progress[has]).max(initial=0)))
        return {"steps": int(t), "tasks_finished": int(self.tasks_finished),
                "errands_finished": int(self.errands_finished),
                "throughput": self.tasks_finished / steps,
                "mean_task_latency": float(np.mean(self.latencies)) if self.latencies else float("nan"),
                "longest_wait": int(wait),
                "longest_errand": max(self.longest_errand, int(open_ages.max(initial=0))),
                "task_trades": int(self.trades), "task_handovers": int(self.handovers)}


class LifelongEnv(BatchEnv):
    """A one-episode BatchEnv whose goals are a TaskBoard's (env.board)."""

    def __init__(self, grid: np.ndarray, starts: np.ndarray, stream, assigner, steps: int,
                 rules: str = "pico", fov: int = 11, name: str = "", reveal: str = "ongoing",
                 tasks: TaskRules = TaskRules()):
        starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
        self.board = TaskBoard(grid, len(starts), stream, assigner, reveal, tasks)
        if len({(int(r), int(c)) for r, c in starts}) != len(starts):
            raise ValueError(f"{name}: two agents share a start cell")
        super().__init__([Instance(grid, starts, starts, name=name)], rules=rules, max_steps=steps, fov=fov)

    def reset(self):
        self.goals = np.stack([i.starts for i in self.instances]).astype(np.int64)
        super().reset()
        self.board.reset(self.pos[0], self.goals[0])

    def _check_success(self):
        pass  # lifelong: the episode runs to max_steps

    def step(self, actions) -> np.ndarray:
        before = self.pos[0].copy()
        ev = super().step(actions)
        self.board.step(before, self.pos[0], self.t)
        return ev

    def record(self) -> dict:
        c = {k: int(v[0]) for k, v in self.counts.items()}
        steps = max(self.t, 1)
        return {**self.board.record(self.t), "CA": c["CA"], "CO": c["CO"], "OOB": c["OOB"], "CR": c["CA"] / steps,
                "TM": c["TM"], "moves": c["moves"]}


def run_lifelong(planner, env: LifelongEnv, rng: np.random.Generator, progress=None) -> dict:
    """Run `planner` (a policy: reset/act) on `env` for its max_steps; returns env.record() with
    the wall and CPU time of this process and agent-steps per (wall) second."""
    from .planners import is_policy

    if not is_policy(planner):
        raise ValueError(f"{type(planner).__name__} plans whole paths once; lifelong runs need a planner "
                         "that acts every step (pico, pico-heuristic, pibt, greedy, random)")
    t0, c0 = time.perf_counter(), time.process_time()
    planner.reset(env, rng)
    while not env.done.all():
        env.step(planner.act(env, rng))
        if progress is not None:
            progress.update(1)
    wall = time.perf_counter() - t0
    rec = env.record()
    rec["wall_s"] = round(wall, 2)
    rec["cpu_s"] = round(time.process_time() - c0, 2)  # (on a loaded machine wall_s is longer)
    rec["agent_steps_per_s"] = round(env.n_agents * env.t / max(wall, 1e-9), 1)
    return rec


def run_async_lifelong(decider, env: LifelongEnv, world, steps: int, rng: np.random.Generator) -> dict:
    """env's instance and task board in the asynchronous world (sim.async_exec) for `steps` move
    durations -> its record, with wall and CPU time and agent decisions per (wall) second."""
    from .async_exec import run_episode

    t0, c0 = time.perf_counter(), time.process_time()
    rec = run_episode(env.instances[0], decider, world, steps, rng, env.board)
    wall = time.perf_counter() - t0
    rec["wall_s"] = round(wall, 2)
    rec["cpu_s"] = round(time.process_time() - c0, 2)
    rec["decisions_per_s"] = round(rec["counts"]["decisions"] / max(wall, 1e-9), 1)
    return rec


LIFELONG_METRICS = ("tasks_finished", "errands_finished", "throughput", "mean_task_latency", "longest_wait",
                    "longest_errand", "CA", "CO")


def format_lifelong_table(results: list[dict]) -> str:
    """One row per (planner, instance, agents)."""
    heads = ("tasks", "errands", "thru/step", "latency", "long.wait", "long.errand", "CA", "CO", "wall_s", "cpu_s")
    keys = LIFELONG_METRICS + ("wall_s", "cpu_s")
    if any("VC" in c for res in results for c in res["cells"]):  # asynchronous runs: the physical conflicts
        heads, keys = heads[:-2] + ("VC", "SW") + heads[-2:], keys[:-2] + ("VC", "SW") + keys[-2:]
    lines = [f"{'planner':<12}{'instance':<34}{'agents':>7}" + "".join(f"{h:>12}" for h in heads)]
    lines.append("-" * len(lines[0]))
    for res in results:
        for c in res["cells"]:
            row = f"{res['planner']:<12}{c['instance'][-33:]:<34}{c['agents']:>7}"
            for k in keys:
                v = c[k]
                row += f"{v:>12.3f}" if k == "throughput" else f"{v:>12.1f}" if isinstance(v, float) else f"{v:>12}"
            lines.append(row)
    return "\n".join(lines)


def lorr_env(json_path, steps: int, n_agents: int | None = None, rules: str = "pico",
             assigner: str = "greedy", reveal: str = "ongoing", tasks: TaskRules = TaskRules()) -> LifelongEnv:
    """A LoRR 2024 instance (sim.lorr): its starts, its task file in order, numTasksReveal x
    teamSize tasks revealed (teamSize: n_agents if given), the start kit's greedy assigner by default."""
    from .lorr import load_lorr
    from .tasks import ListStream, make_assigner

    inst = load_lorr(json_path, n_agents)
    return LifelongEnv(inst.grid, inst.starts, ListStream(inst.tasks, inst.pool_size), make_assigner(assigner),
                       steps, rules, name=inst.name, reveal=reveal, tasks=tasks)


def generated_env(map_path, scen_path, n_agents: int, seed: int, steps: int, rules: str = "pico",
                  assigner: str = "fifo", reveal: str = "unassigned", tasks: TaskRules = TaskRules()) -> LifelongEnv:
    """A MovingAI map with the first `n_agents` starts of a .scen and seeded goals (sim.tasks.GoalStream,
    a pool of n_agents unassigned goals); each free agent takes the next goal of the stream by default."""
    from .movingai import load_instance
    from .tasks import GoalStream, make_assigner

    inst = load_instance(map_path, scen_path, n_agents)
    stream = GoalStream(inst.grid, inst.starts, n_agents, np.random.default_rng([seed, 0x7a5c]))
    return LifelongEnv(inst.grid, inst.starts, stream, make_assigner(assigner), steps, rules,
                       name=f"{scen_path}", reveal=reveal, tasks=tasks)


def make_lifelong_env(lorr=None, map_path=None, scen=None, agents: int | None = None, seed: int = 0, steps: int = 1000,
                      rules: str = "pico", assigner=None, reveal=None, tasks: TaskRules = TaskRules()) -> LifelongEnv:
    """The env of one lifelong cell: a LoRR instance (`lorr`, its first `agents` starts; greedy
    assigner, ongoing reveal by default) or generated goals on a MovingAI map (`map_path`, `scen`,
    `agents`, seeded by `seed`; fifo, unassigned) (`pico eval --lifelong`, the sim node, the monitor)."""
    if lorr:
        return lorr_env(lorr, steps, agents, rules, assigner or "greedy", reveal or "ongoing", tasks)
    return generated_env(map_path, scen, agents, seed, steps, rules, assigner or "fifo", reveal or "unassigned", tasks)


def lifelong_rng(seed: int, n_agents: int) -> np.random.Generator:
    """The planner's Generator of a lifelong cell (`pico run --lifelong` seeds its agents from it too)."""
    return np.random.default_rng([seed, n_agents])


def run_lifelong_cells(planner_name: str, options: dict, steps: int, seed: int = 0, rules: str = "pico",
                       lorr=None, map_path=None, scen=None, agents=None, assigner=None, reveal=None,
                       tasks: TaskRules = TaskRules(), progress: bool = False, world=None) -> dict:
    """`pico eval --lifelong` for one planner: a cell per LoRR instance x agent count (agents None:
    the instance's team), or per agent count on a MovingAI map with generated goals. Seeded by
    (seed, agents): the planner's generator; generated goals by the seed alone. world: AsyncSettings
    for `--async` (the same instance and task board in sim.async_exec's world, `steps` move
    durations long; the planner's asynchronous form decides)."""
    from tqdm import tqdm

    from .registry import make_decider, make_planner

    planner = make_planner(planner_name, options) if world is None else make_decider(planner_name, options)
    if lorr:
        jobs = [(j, n) for j in lorr for n in (agents or [None])]
    else:
        jobs = [(None, n) for n in agents]
    cells, t0 = [], time.perf_counter()
    for json_path, n in jobs:
        env = make_lifelong_env(json_path, map_path, scen, n, seed, steps, rules, assigner, reveal, tasks)
        rng = lifelong_rng(seed, env.n_agents)
        if world is None:
            bar = tqdm(total=steps, desc=f"{planner_name} {env.n_agents} agents", unit="step", disable=not progress)
            rec = run_lifelong(planner, env, rng, bar)
            bar.close()
        else:
            rec = run_async_lifelong(planner, env, world, steps, rng)
        h, w = env.grid.shape[1:]
        cells.append({"size": max(h, w), "agents": env.n_agents, "density": round(float(env.grid.mean()), 2),
                      "episodes": 1, "instance": env.instances[0].name, "height": h, "width": w,
                      **env.board.describe(), **rec})
    mode = {} if world is None else {"mode": "async", "async": asdict(world)}
    return {"planner": planner_name, "rules": rules, "lifelong": True, **mode, "steps": steps, "seed": seed,
            "options": {k: v for k, v in options.items() if isinstance(v, (str, int, float, bool))},
            "wall_s": round(time.perf_counter() - t0, 2), "cells": cells}
