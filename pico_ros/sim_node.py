"""`pico-sim`: the simulator as a ROS 2 node, a thin adapter around sim.env.BatchEnv (B = 1).

Per episode it publishes the map and each agent's goal (latched); then per tick: /clock
(tick t = t seconds of sim time), each agent's tick (pico.tick/1: its cell; the agents build
their observations themselves, sim.observe.observe_one; the sim's own only with `publish_obs`, a
debug topic), exec state and pose (the bridge contract, pico_msgs_py.bridge: the sim is the bridge
of every AGV; after the step each moving AGV's `moving` state), markers and /diagnostics;
it collects each agent's command (pico.cmd/2: the next cell) for that tick until all have come or `cmd_deadline_s` has
passed (`first_deadline_s` at an episode's first tick; a missing command means stay, and is counted), and steps the env, so the step rules
are sim's. With `shield` on, the agents send their intents (logits, priority, stuck) instead of
commands and the sim chooses the joint action with the collision shield (sim/pibt.py, the same
code as `pico eval --shield`); a missing intent means stay, as a missing command does.
Every message received is counted once per topic by its outcome (pico_msgs_py.counts: accepted,
or the reason it was dropped), every tick (and debug observation) sent is counted too; no
message, however malformed, raises out of a callback. With a fleet key (`fleet_key_file`, else
the file $PICO_FLEET_KEY_FILE names; pico_msgs_py.auth) the sim seals its ticks (and debug
observations) and accepts a command (or intent) for an AGV only sealed by that AGV's agent;
unsealed, forged, replayed and foreign ones are dropped and counted, as are malformed, spoofed,
late, stale, future and duplicate ones. After each episode the results file (if any) is
rewritten with every finished episode's record: the fields of `pico eval`'s per-episode record,
plus "episode", "paths" and a "ros" block of counters; the file's "topics" holds the run's
message counts so far.
The records hold the physical safety metrics (VC, SW, NM) and each agent's cell `occupancy`
(sim/occupancy.py), its times in seconds of sim time. `delay_prob` / `delay_max` make moves start
late as `pico eval --delay-prob` does (sim/delays.py; a late agent's commands are ignored until it
has arrived; episode k's stalls are drawn from default_rng([seed, DELAY_STREAM, k])).

Parameters (ROS parameters, so `--ros-args -p name:=value` or `--params-file file.yaml`):
see SimConfig. Instances come from `map` + `scen` (MovingAI, the same instance every episode)
or, without them, from sim.generate with `size`, `density`, `agents`, `seed` (episode k is the
k-th draw of one seeded stream). Ticks are global and monotonic over episodes: episode k's
first tick follows episode k-1's last.
"""
from __future__ import annotations

import dataclasses
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from pico_msgs_py import (CellPose, ClusterMessage, Command, ExecState, Expect, GridMap, Intent, Metrics, SchemaError,
                          TickPose, clock_msg)
from pico_msgs_py.bridge import IDLE, MOVING, STALLED, refusal
from pico_msgs_py import auth
from pico_msgs_py.agent import observation_bytes
from pico_msgs_py.cdr import read_multiarray
from pico_msgs_py.counts import TopicCounts, receive
from pico_msgs_py.markers import scene_markers
from pico_ros.env import init_ros
from pico_ros.files import write_json
from pico_ros.intake import behind
from pico_ros.params import ParamError, coerce
from sim.actions import action_between
from sim.delays import DelayConfig
from sim.env import BatchEnv
from sim.errors import InputError
from sim.pibt import Shield, ShieldConfig
from sim.rules import RULES
from sim.settings import Settings

EXECUTORS = ("events", "single")
DRAIN_S = 0.2  # after the last episode: messages still on their way are received and counted
DELAY_STREAM = 7  # seeds episode k's stall schedule as default_rng([seed, DELAY_STREAM, k])


class ConfigError(ParamError):
    """A parameter value the sim node cannot run with."""


@dataclass(frozen=True)
class SimConfig:
    map: str = ""                # MovingAI .map; empty: generate instances
    scen: str = ""               # MovingAI .scen for `map`
    agents: int = 0              # agents to use (0: all of the scen; 8 when generating)
    episodes: int = 1
    seed: int = 0
    size: int = 20               # generated map side
    density: float = 0.0         # generated obstacle density
    rules: str = "pico"          # sim.rules rule set
    max_steps: int = 256
    fov: int = 11
    resolution: float = 1.0      # metres per cell
    cmd_deadline_s: float = 1.0  # per tick, after the observations go out
    # an episode's first tick: the agents first make their distance maps and the model's first batch
    # (100 agents with highways in one process take over a second), so a tight per-tick deadline
    # would make everyone stay at tick 0 and the run no longer retrace `pico eval`
    first_deadline_s: float = 10.0
    start_timeout_s: float = 30.0  # wait this long for every agent to connect before tick 0
    tick_period_s: float = 0.0   # minimum wall time per tick (0: as fast as the agents answer)
    results: str = ""            # results JSON path (empty: none)
    record_paths: bool = True    # include each agent's path in the records
    markers: bool = True
    # Colour the markers by CBRP role (heads and their fields of view): the sim then subscribes to
    # /pico/cluster, so each agent's cluster message of every tick is sealed and sent to the sim and
    # verified there (at 64 agents, a quarter of the sim's CPU), instead of staying in its process.
    role_markers: bool = False
    executor: str = "events"     # "events" (EventsExecutor) or "single"
    # The agents' setting of the same name (sim.settings.Settings, the same default): choose the
    # joint action from the agents' intents (sim/pibt.py), moves ranked with the distance weight.
    shield: bool = Settings().shield
    shield_beta: float = Settings().shield_beta
    fleet_key_file: str = ""     # fleet key (pico_msgs_py.auth); empty: $PICO_FLEET_KEY_FILE, else no authentication
    publish_obs: bool = False    # also send each agent the observation made here (/agv_<id>/obs, debug)
    delay_prob: float = 0.0      # a move starts late with this probability per agent and tick (sim/delays.py)
    delay_max: int = 5           # by 1..delay_max ticks
    # Bag recorders in the run (pico run --bag): before tick 0 the sim also waits until each has
    # subscribed to every topic it publishes, so a bag holds the whole run from tick 0.
    recorders: int = 0
    # Lifelong operation (docs/lifelong.md, sim/lifelong.py): one run of max_steps ticks in which
    # the sim's task assigner gives each agent its next errand on arrival (/agv_<id>/goal, stamped
    # with the tick it applies from). Tasks from a LoRR instance (`lorr`, its .json) or, with
    # `map` + `scen`, seeded generated goals (`seed`). assigner/reveal: "" for the defaults of
    # `pico eval --lifelong` (greedy/ongoing for LoRR, fifo/unassigned for generated goals).
    # max_working, swap_tasks, redispatch: sim.lifelong.TaskRules (the cap on agents holding
    # tasks, a fraction of the free cells, 0: none; trades with neighbours; handovers to idle agents).
    lifelong: bool = False
    lorr: str = ""
    assigner: str = ""
    reveal: str = ""
    max_working: float = 0.0
    swap_tasks: bool = False
    redispatch: bool = False

    def __post_init__(self):
        if self.lifelong:
            if bool(self.lorr) == bool(self.map):
                raise ConfigError("lifelong needs either lorr (a LoRR .json) or map + scen")
            if self.map and not self.agents:
                raise ConfigError("lifelong with map + scen needs agents >= 1")
            if self.episodes != 1 or self.delay_prob > 0:
                raise ConfigError("lifelong runs are one episode without delays (episodes 1, delay_prob 0)")
        else:
            from sim.lifelong import TaskRules

            name = next((k for k in ("lorr", *TaskRules.__dataclass_fields__) if getattr(self, k)), "")
            if name:
                raise ConfigError(f"{name} is for lifelong runs (lifelong:=true)")
        try:
            self.task_rules()
        except ValueError as e:
            raise ConfigError(str(e)) from None
        if bool(self.map) != bool(self.scen):
            raise ConfigError("map and scen go together: give both or neither")
        if self.recorders < 0:
            raise ConfigError(f"recorders must be >= 0, got {self.recorders}")
        for name in ("episodes", "size", "max_steps", "fov"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.agents < 0:
            raise ConfigError(f"agents must be >= 0, got {self.agents}")
        if self.fov % 2 != 1:
            raise ConfigError(f"fov must be odd, got {self.fov}")
        if self.rules not in RULES:
            raise ConfigError(f"rules must be one of {', '.join(RULES)}, got {self.rules!r}")
        for name in ("cmd_deadline_s", "first_deadline_s", "start_timeout_s", "tick_period_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} must be finite and >= 0, got {v}")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise ConfigError(f"resolution must be > 0, got {self.resolution}")
        if not 0.0 <= self.density < 1.0:
            raise ConfigError(f"density must be in [0, 1), got {self.density}")
        if self.executor not in EXECUTORS:
            raise ConfigError(f"executor must be one of {EXECUTORS}, got {self.executor!r}")
        try:
            self.shield_config()
        except ValueError as e:
            raise ConfigError(f"shield_beta: {e}") from None
        try:
            self.delay_config()
        except ValueError as e:
            raise ConfigError(str(e)) from None

    def task_rules(self):
        from sim.lifelong import TaskRules

        return TaskRules(self.max_working, self.swap_tasks, self.redispatch)

    def delay_config(self) -> DelayConfig:
        return DelayConfig(self.delay_prob, self.delay_max)

    def shield_config(self) -> ShieldConfig:
        return ShieldConfig(beta=self.shield_beta)


def lifelong_env(cfg: SimConfig):
    """The lifelong env of `pico eval --lifelong` (sim.lifelong: the same stream, assigner and
    bookkeeping), with the trajectory kept for the records."""
    from sim.lifelong import make_lifelong_env

    env = make_lifelong_env(cfg.lorr, cfg.map, cfg.scen, cfg.agents or None, cfg.seed, cfg.max_steps, cfg.rules,
                            cfg.assigner, cfg.reveal, cfg.task_rules())
    if env.fov != cfg.fov:
        raise ConfigError(f"lifelong runs use fov {env.fov}, got {cfg.fov}")
    return env


def load_instances(cfg: SimConfig):
    """One Instance per episode."""
    if cfg.lifelong:
        return [lifelong_env(cfg).instances[0]]
    if cfg.map:
        from sim.movingai import load_instance

        inst = load_instance(cfg.map, cfg.scen, cfg.agents or None)
        return [inst] * cfg.episodes
    from sim.generate import GenConfig, generate

    gen = GenConfig(size=cfg.size, density=cfg.density, n_agents=cfg.agents or 8)
    rng = np.random.default_rng(cfg.seed)
    return [generate(gen, rng) for _ in range(cfg.episodes)]


def _percentile_ms(xs, q) -> float:
    return round(float(np.percentile(xs, q)) * 1000, 3) if xs else 0.0


class SimNode:
    """Owns the rclpy node, its publishers and subscriptions, and the episode loop (run())."""

    def __init__(self, context=None, overrides: dict | None = None):
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.node import Node

        from pico_msgs_py import topics

        self.topics = topics
        self.node = Node(topics.SIM_NODE, context=context)
        desc = ParameterDescriptor(dynamic_typing=True)
        values = {}
        for f in dataclasses.fields(SimConfig):
            default = (overrides or {}).get(f.name, f.default)
            values[f.name] = self.node.declare_parameter(f.name, default, desc).value
        self.cfg = coerce(SimConfig, values, ConfigError)
        self.log = self.node.get_logger()
        key = auth.key_from(self.cfg.fleet_key_file)  # FleetKeyError: one clear line
        self.signer = auth.Signer(key, auth.SIM) if key is not None else None
        self.verifier = auth.Verifier(key)
        if key is None:
            self.log.warning("no fleet key: commands are not authenticated (pico_msgs_py.auth)")
        self.counts = TopicCounts()
        self.instances = load_instances(self.cfg)
        self.n = self.instances[0].n_agents
        self.stop_requested = False
        self.tick = 0
        self.episode = 0
        self.records: list[dict] = []
        self._make_endpoints()
        self.executor = self._make_executor(context)
        self.executor.add_node(self.node)

    # --- setup -----------------------------------------------------------------------------

    def _make_executor(self, context):
        if self.cfg.executor == "events":
            from rclpy.experimental.events_executor import EventsExecutor

            return EventsExecutor(context=context)
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)

    def _make_endpoints(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import OccupancyGrid
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float32MultiArray, UInt8MultiArray
        from visualization_msgs.msg import MarkerArray

        t, node = self.topics, self.node
        self.pub_map = node.create_publisher(OccupancyGrid, t.MAP, t.LATCHED_QOS)
        self.pub_clock = node.create_publisher(Clock, t.CLOCK, t.CLOCK_QOS)
        self.pub_diag = node.create_publisher(DiagnosticArray, t.DIAGNOSTICS, t.DIAGNOSTICS_QOS)
        self.pub_markers = node.create_publisher(MarkerArray, t.MARKERS, t.MARKERS_QOS)
        # each agent's tick (its cell: the agents observe for themselves); the sim's own
        # observations only on request (publish_obs, a debug topic)
        self.pub_tick = [node.create_publisher(Float32MultiArray, t.tick_topic(i), t.OBS_QOS) for i in range(self.n)]
        self.pub_obs = ([node.create_publisher(Float32MultiArray, t.obs_topic(i), t.OBS_QOS) for i in range(self.n)]
                        if self.cfg.publish_obs else [])
        self.pub_pose = [node.create_publisher(PoseStamped, t.pose_topic(i), t.SENSOR_QOS) for i in range(self.n)]
        # the bridge contract (pico_msgs_py.bridge): each AGV's execution state
        self.pub_exec = [node.create_publisher(Float32MultiArray, t.exec_topic(i), t.EXEC_QOS) for i in range(self.n)]
        self.pub_goal = [node.create_publisher(PoseStamped, t.goal_topic(i), t.LATCHED_QOS) for i in range(self.n)]
        # The agents' answers: commands, or with the shield on their intents (the sim then chooses)
        # raw: the bytes as sent, read by pico_msgs_py.cdr, so even undeserializable ones are counted
        if self.cfg.shield:
            self.sub_cmd = [node.create_subscription(Float32MultiArray, t.intent_topic(i), self._command_cb(i, Intent),
                                                     t.COMMAND_QOS, raw=True) for i in range(self.n)]
        else:
            self.sub_cmd = [node.create_subscription(UInt8MultiArray, t.cmd_topic(i), self._command_cb(i, Command),
                                                     t.COMMAND_QOS, raw=True) for i in range(self.n)]
        # The agents' roles only colour the markers: they come from the cluster messages (each
        # agent's role after the election), heard only with role_markers (one per agent per tick).
        self.sub_cluster = (node.create_subscription(Float32MultiArray, t.CLUSTER, self._on_cluster, t.SHARED_QOS,
                                                     raw=True)
                            if self.cfg.markers and self.cfg.role_markers else None)
        self.fleet = frozenset(str(i) for i in range(self.n))
        self.pending = np.full(self.n, -1, dtype=np.int64)
        # the bridge contract's bookkeeping per AGV: the cells at this tick (a command names the next
        # cell: the action is the move to it), refusals and their last reason, the tick of the
        # command a late move carries out
        self.cells = np.zeros((self.n, 2), dtype=np.int64)
        self.grid = self.instances[0].grid
        self.refused = np.zeros(self.n, dtype=np.int64)
        self.why = ["none"] * self.n
        self.carrying = np.zeros(self.n, dtype=np.int64)
        self._after_ticks: list = []  # what a tick's step leaves to send once the next tick is out
        self.intents: list[Intent | None] = [None] * self.n
        self.collecting = False
        self.dropped = Counter()        # command drops by reason, this episode
        self.cluster_dropped = Counter()
        self.roles: dict[int, str] = {}

    # --- callbacks (never raise: a bad message is counted, not fatal) -------------------------

    def _open(self, msg, topic: str, senders, dtype: str = "<f4"):
        """A received message (serialized bytes, or a message object in tests) checked for its
        seal and returned with the trailer removed; raises SchemaError / CDRError."""
        if isinstance(msg, bytes):
            msg = read_multiarray(msg, dtype)
        return self.verifier.open(msg, topic, senders)[1]

    def _command_cb(self, agent: int, schema=Command):
        topic = (self.topics.intent_topic if schema is Intent else self.topics.cmd_topic)(agent)
        own, dtype = frozenset((str(agent),)), ("u1" if schema is Command else "<f4")

        def handle(msg):
            cmd = schema.from_msg(self._open(msg, topic, own, dtype), Expect(n_agents=self.n, agent=agent))
            if cmd.tick < self.tick:
                return behind(cmd.tick, self.tick)  # late (a slow agent or link) or stale (a replay)
            if cmd.tick > self.tick:
                return "future"
            if not self.collecting:
                return "late"  # this tick's, after its deadline: the agent stayed (counted missing)
            if self.pending[agent] >= 0:
                return "duplicate"
            if schema is Intent:
                self.intents[agent] = cmd
                self.pending[agent] = 0  # (in; the shield chooses the action)
                return None
            cell, target = tuple(self.cells[agent].tolist()), (cmd.row, cmd.col)
            why = refusal(self.grid, cell, target)
            if why != "none":  # refused, counted, reported in the exec state
                self.refused[agent] += 1
                self.why[agent] = why
            # Not next to its cell: it stays. Into an obstacle or off the map by one step: the step
            # rules refuse the move (and count it, as pico eval does).
            near = abs(target[0] - cell[0]) + abs(target[1] - cell[1]) <= 1
            self.pending[agent] = action_between(cell, target) if near else 0
            return None

        def cb(msg):
            outcome = receive(self.counts, topic, handle, msg, self.log.warning)
            if outcome != "accepted":
                self.dropped[outcome] += 1
                self.log.debug(f"dropped a message on {topic}: {outcome}")
        return cb

    def _on_cluster(self, msg):
        def handle(m):
            c = ClusterMessage.from_msg(self._open(m, self.topics.CLUSTER, self.fleet), Expect(n_agents=self.n))
            self.roles[c.agent] = c.role

        outcome = receive(self.counts, self.topics.CLUSTER, handle, msg, self.log.warning)
        if outcome != "accepted":
            self.cluster_dropped[outcome] += 1

    # --- the loop ------------------------------------------------------------------------------

    def _spin(self, seconds: float) -> None:
        """Process callbacks for up to `seconds` (returns early once all commands are in)."""
        end = time.monotonic() + seconds
        while not self.stop_requested:
            left = end - time.monotonic()
            if left <= 0 or (self.collecting and (self.pending >= 0).all()):
                return
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def wait_for_agents(self) -> list[int]:
        """Wait until every agent's tick and cmd topics are matched (and the recorders, if any, have
        subscribed to all the sim's topics); return the ids still missing."""
        end = time.monotonic() + self.cfg.start_timeout_s
        rec = self.cfg.recorders
        others = [self.pub_clock, self.pub_diag, self.pub_markers, *self.pub_pose, *self.pub_exec, *self.pub_goal]
        while True:
            # (an agent fed with the sim's own observations, publish_obs, counts as connected too)
            missing = [i for i in range(self.n) if self.sub_cmd[i].get_publisher_count() == 0
                       or (self.pub_tick[i].get_subscription_count() < 1 + rec
                           and not (self.pub_obs and self.pub_obs[i].get_subscription_count() >= 1 + rec))]
            recorded = all(p.get_subscription_count() >= rec for p in others)
            if (not missing and recorded) or time.monotonic() >= end or self.stop_requested:
                if not recorded:
                    self.log.warning("starting before the bag recorder subscribed to every topic")
                return missing
            self._spin(0.05)

    def run(self) -> int:
        """All episodes; 0 when done, 130 when stopped by a signal (results so far are written)."""
        missing = self.wait_for_agents()
        if missing:
            self.log.warning(f"starting without agents {missing} (they stay until they connect)")
        for k, inst in enumerate(self.instances):
            if self.stop_requested:
                break
            self.episode = k
            self.records.append(self._run_episode(inst))
            self._write_results()
            r = self.records[-1]
            head = (f"tasks={r['tasks_finished']} errands={r['errands_finished']}" if self.cfg.lifelong
                    else f"SR={r['SR']:.0f} MS={r['MS']}")
            self.log.info(f"episode {k}: {head} CA={r['CA']} CO={r['CO']} "
                          f"missing={r['ros']['missing_commands']} dropped={sum(r['ros']['dropped_commands'].values())}")
            self.tick += 1  # the next episode starts on a fresh tick
        if not self.stop_requested:
            self._spin(DRAIN_S)  # what is already on its way is counted too
        self._drain()
        self._write_results()  # the message counts up to the end
        return 130 if self.stop_requested else 0

    def _drain(self, timeout_s: float = 0.5) -> None:
        """Give subscribers a moment to acknowledge the last metrics before the process exits
        (acks follow the writer's heartbeat, so this may take the whole timeout)."""
        from rclpy.duration import Duration

        self.pub_diag.wait_for_all_acked(Duration(seconds=timeout_s))

    def _run_episode(self, inst) -> dict:
        cfg = self.cfg
        if cfg.lifelong:
            env = lifelong_env(cfg)  # (its first errands assigned: env.goals)
        else:
            # The episode's own stall stream (sim.delays), and the trajectory for the safety metrics.
            env = BatchEnv([inst], rules=cfg.rules, max_steps=cfg.max_steps, fov=cfg.fov, delays=cfg.delay_config(),
                           delay_rngs=[np.random.default_rng([cfg.seed, DELAY_STREAM, self.episode])], trace=True)
        goals = env.goals[0] if cfg.lifelong else inst.goals
        gmap = GridMap(inst.grid, cfg.resolution, self.tick)
        self.frame = gmap.frame
        self.grid = inst.grid
        self.carrying[:] = 0
        self.pub_map.publish(gmap.to_msg())
        for i, g in enumerate(goals.tolist()):
            self.pub_goal[i].publish(CellPose(g[0], g[1], self.tick).pose_bytes(self.frame))
        cpu0 = time.process_time()
        self.dropped.clear()
        self.cluster_dropped.clear()
        self.roles.clear()
        if cfg.shield:
            self.shield = Shield(cfg.shield_config())
            self.shield.reset(inst.grid[None], goals[None], cfg.rules)
        start_tick, missing_total, tick_wall = self.tick, 0, []
        paths = [[p] for p in env.pos[0].tolist()]
        t_ep = time.perf_counter()
        while True:
            t0 = time.monotonic()
            self._publish_state(env)
            if env.done[0] or self.stop_requested:
                break
            actions, missing = self._collect(env, first=self.tick == start_tick)
            if self.stop_requested:
                break  # a half-collected tick is not stepped
            missing_total += missing
            before = env.goals[0].copy()
            cells, was_busy = env.pos[0].copy(), env.busy[0].copy()
            env.step(actions[None])
            if cfg.lifelong:
                self._publish_errands(env, before)
            for path, p in zip(paths, env.pos[0].tolist()):
                path.append(p)
            tick_wall.append(time.monotonic() - t0)
            # sent once the next tick has gone out (_publish_state): the agents need neither to start it
            self._after_ticks = [lambda c=cells, b=was_busy, t=self.tick: self._publish_moves(env, c, b, t),
                                 lambda m=missing_total, w=tick_wall[-1], t=self.tick: self._publish_metrics(env, m, w, t)]
            self.tick += 1
            rest = cfg.tick_period_s - (time.monotonic() - t0)
            if rest > 0:
                self._spin(rest)
        if cfg.lifelong:  # the lifelong metrics of `pico eval --lifelong` (LifelongEnv.record)
            rec = env.record()
            rec.update(instance=env.instances[0].name, **env.board.describe(), cpu_s=round(time.process_time() - cpu0, 2),
                       errand_log=[list(e) for e in env.board.log])
        else:
            rec = env.records()[0]
            # occupancy in seconds of sim time (/clock: tick t = t s), not ticks of the episode
            rec["occupancy"] = [[[x, y, t0 + start_tick, t1 + start_tick] for x, y, t0, t1 in held]
                                for held in rec["occupancy"]]
        rec.update(episode=self.episode, rules=cfg.rules, max_steps=cfg.max_steps, n_agents=self.n,
                   complete=bool(env.done[0]))
        if cfg.record_paths:
            # MovingAI [x, y] = [col, row] from t = 0, as sim.validate.validate_paths reads them.
            rec["paths"] = [[[c, r] for r, c in path] for path in paths]
        rec["ros"] = {
            "first_tick": start_tick, "last_tick": self.tick, "missing_commands": missing_total,
            "dropped_commands": dict(sorted(self.dropped.items())),
            "dropped_cluster_messages": dict(sorted(self.cluster_dropped.items())),
            "wall_s": round(time.perf_counter() - t_ep, 3),
            "tick_p50_ms": _percentile_ms(tick_wall, 50), "tick_p99_ms": _percentile_ms(tick_wall, 99),
        }
        self._publish_metrics(env, missing_total, 0.0, final=rec)
        return rec

    def _publish_errands(self, env, before: np.ndarray) -> None:
        """Lifelong: after a step, the goal of the next tick (stamped with it) for every agent whose
        goal changed and every agent standing on its goal (it waits for one: AgentCore._goal_in),
        sent before that tick."""
        goals, pos = env.goals[0], env.pos[0]
        if self.cfg.shield:
            self.shield.follow_goals(env.goals)
        send = (goals != before).any(-1) | (pos == goals).all(-1)
        for i in np.flatnonzero(send).tolist():
            self.pub_goal[i].publish(CellPose(int(goals[i, 0]), int(goals[i, 1]), self.tick + 1).pose_bytes(self.frame))

    def _publish_state(self, env) -> None:
        """/clock, then each agent's tick (so the agents start at once: what follows is built while
        they work), then what the last tick's step left to send (its moves' exec states and its
        /diagnostics: _after_ticks), this tick's exec states (pico_msgs_py.bridge), poses, markers."""
        self.pub_clock.publish(clock_msg(self.tick))
        pos = env.pos[0]
        self.cells[:] = pos
        if not env.done[0]:  # the final state is shown, not acted on
            self.pending[:] = -1
            self.collecting = True
            busy, dest = env.busy[0].tolist(), env.dest[0].tolist()  # late moves (sim.delays)
            ticks = [self._sealed(TickPose(i, self.episode, self.tick, r, c, int(busy[i]), *dest[i]),
                                  self.topics.tick_topic(i)) for i, (r, c) in enumerate(pos.tolist())]
            for i, (pub, msg) in enumerate(zip(self.pub_tick, ticks)):
                pub.publish(msg)
                self.counts.add_sent(self.topics.tick_topic(i))
        if not env.done[0] and self.pub_obs:
            obs, goal_vec = env.observe()
            # Serialized in one go from the env's arrays (valid by construction, so not re-checked
            # field by field as Observation() would): the sim sends n x 487 floats every tick.
            values = np.concatenate([goal_vec[0], obs[0].reshape(self.n, -1)], axis=1).astype("<f4")
            # all built first, then sent back to back: an agent's latency counts from its own
            # observation's arrival, and its process starts the tick once all of them are in
            msgs = [observation_bytes(i, self.episode, self.tick, r, c, self.cfg.fov, values[i])
                    for i, (r, c) in enumerate(pos.tolist())]
            if self.signer is not None:
                msgs = [self.signer.seal_bytes(m, self.topics.obs_topic(i)) for i, m in enumerate(msgs)]
            for i, (pub, msg) in enumerate(zip(self.pub_obs, msgs)):
                pub.publish(msg)
                self.counts.add_sent(self.topics.obs_topic(i))
        after, self._after_ticks = self._after_ticks, []
        for send in after:
            send()
        self._publish_exec(env)  # after the ticks: the agents need not wait for it (64 sealed: ~8 ms)
        for i, (r, c) in enumerate(pos.tolist()):
            self.pub_pose[i].publish(CellPose(r, c, self.tick).pose_bytes(self.frame))
        if self.cfg.markers:
            self.pub_markers.publish(scene_markers(self.frame, self.tick, pos, env.goals[0], self.roles, self.cfg.fov))

    def _sealed(self, msg, topic: str) -> bytes:
        """A schema object serialized, and sealed when the run has a fleet key."""
        return self.signer.seal_schema(msg, topic) if self.signer is not None else msg.to_bytes()

    def _send_exec(self, i: int, tick: int, state: str, cell, dest, stamp: int | None = None) -> None:
        """stamp: the tick whose time it reports (default: the current one)."""
        st = ExecState(i, tick, state, int(cell[0]), int(cell[1]), int(dest[0]), int(dest[1]),
                       self.tick if stamp is None else stamp, 0, int(self.refused[i]), self.why[i])
        topic = self.topics.exec_topic(i)
        self.pub_exec[i].publish(self._sealed(st, topic))
        self.counts.add_sent(topic)

    def _publish_exec(self, env) -> None:
        """Each AGV's execution state (pico_msgs_py.bridge) as tick t begins (stamp t s): idle on its
        cell, taking the command of tick t, or stalled in a late move (sim.delays)."""
        pos, busy, dest = env.pos[0].tolist(), env.busy[0].tolist(), env.dest[0].tolist()
        for i in range(self.n):
            if busy[i]:
                self._send_exec(i, int(self.carrying[i]), STALLED, pos[i], dest[i])
            else:
                self._send_exec(i, self.tick, IDLE, pos[i], pos[i])

    def _publish_moves(self, env, cells: np.ndarray, was_busy: np.ndarray, tick: int | None = None) -> None:
        """After the step of tick t (it takes t .. t + 1 s; default: the current one): moving for the
        AGVs whose cell changed, stalled for those whose move of this tick starts late; the others'
        state still holds."""
        tick = self.tick if tick is None else tick
        pos, busy, dest = env.pos[0], env.busy[0], env.dest[0]
        for i in np.flatnonzero((pos != cells).any(-1)).tolist():  # (a late move: its command's tick)
            self._send_exec(i, int(self.carrying[i]) if was_busy[i] else tick, MOVING, cells[i], pos[i], tick)
        for i in np.flatnonzero(busy & ~was_busy).tolist():
            self.carrying[i] = tick
            self._send_exec(i, tick, STALLED, cells[i], dest[i], tick)

    def _collect(self, env, first: bool = False) -> tuple[np.ndarray, int]:
        """The actions for the current tick: commands received before the deadline (the episode's
        first tick: first_deadline_s, if longer), else stay (with the shield: its joint action from
        the intents received; a missing one stays put)."""
        self._spin(max(self.cfg.cmd_deadline_s, self.cfg.first_deadline_s) if first else self.cfg.cmd_deadline_s)
        self.collecting = False
        got = self.pending >= 0
        if not self.cfg.shield:
            return np.where(got, self.pending, 0), int((~got).sum())
        logits = np.full((self.n, 5), -np.inf)
        logits[:, 0] = 0.0  # a silent agent can only stay (it is not asked to make way)
        priority, stuck = np.zeros(self.n), np.zeros(self.n, dtype=bool)
        for i in np.flatnonzero(got):
            it = self.intents[i]
            logits[i], priority[i], stuck[i] = it.logits, it.priority, it.stuck
        self.intents = [None] * self.n
        actions = self.shield.actions(env.pos, logits[None], priority[None], stuck[None])[0]
        return actions, int((~got).sum())

    def _publish_metrics(self, env, missing: int, tick_s: float, tick: int | None = None, final: dict | None = None):
        """/diagnostics of the step of `tick` (default: the current one), or the episode's record (final)."""
        tick = self.tick if tick is None else tick
        values = {
            "step": int(env.t), "on_goal": int(env.on_goal[0].sum()), "agents": self.n,
            "CA": int(env.counts["CA"][0]), "CO": int(env.counts["CO"][0]), "TM": int(env.counts["TM"][0]),
            "missing_commands": missing, "dropped_commands": int(sum(self.dropped.values())),
            "tick_s": round(float(tick_s), 6),
        }
        message = f"episode {self.episode} step {env.t}"
        if final is not None:
            # every field of the episode's record (sim.metrics.FIELDS, SAFETY_FIELDS): `pico replay --bag` reads them
            values.update({k: final[k] for k in ("SR", "MS", "CR", "SOC", "OOB", "moves", "VC", "SW", "NM")
                           if k in final})
            values["done"] = 1
            values.update(self.counts.metric_values())  # every topic's counts so far
            values.update({k: final[k] for k in ("tasks_finished", "errands_finished") if k in final})
            message = (f"episode {self.episode} finished: " +
                       (f"tasks={final['tasks_finished']}" if "tasks_finished" in final
                        else f"SR={final['SR']:.0f} MS={final['MS']}"))
        m = Metrics("pico_sim", self.episode, tick, values, 0, message)
        self.pub_diag.publish(m.to_msg())

    def _write_results(self) -> None:
        if self.cfg.results:
            write_json(self.cfg.results, {"node": self.topics.SIM_NODE,
                                          "config": dataclasses.asdict(self.cfg),
                                          "episodes": self.records, "topics": self.counts.as_dict()})

    def destroy(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self.node.destroy_node()


def usage() -> str:
    lines = ["usage: pico-sim [--ros-args -p name:=value ... --params-file params.yaml]", "",
             "parameters (node pico_sim):"]
    for f in dataclasses.fields(SimConfig):
        lines.append(f"  {f.name:<16} {type(f.default).__name__:<6} default {f.default!r}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Console entry `pico-sim [--ros-args -p name:=value ... --params-file f.yaml]`."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    args = list(sys.argv if argv is None else argv)
    from rclpy.utilities import remove_ros_args

    if any(a in ("-h", "--help") for a in remove_ros_args(args)[1:]):
        print(usage())
        return 0
    sim, stopped = None, []

    def stop(signum, frame):  # installed first: a stop while the node starts is a clean stop too
        stopped.append(signum)
        if sim is not None:
            sim.stop_requested = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    init_ros(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        try:
            sim = SimNode()
        except (ConfigError, ValueError, OSError) as e:  # (auth.FleetKeyError, InstanceError: ValueErrors)
            print(f"pico-sim: {e}", file=sys.stderr)
            return 2
        if stopped:
            return 130
        from models.cpu import freeze_start_up
        from pico_ros.env import run_profiled

        freeze_start_up()  # (as the agent host: no full collection rescans the start-up each tick)
        return run_profiled(sim.run, "sim")
    finally:
        if sim is not None:
            sim.destroy()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
