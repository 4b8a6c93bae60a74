"""`pico-monitor`: the world's side of a fleet that moves on its own clocks (`pico run --async`). It
steps no one: it publishes /map and each AGV's goal, and measures the episode from what the bridges
report (pico_ros.fleet_watch: SR, makespan, VC / SW / NM, occupancy).

    python -m pico_ros.monitor_node --ros-args -p map:=M.map -p scen:=S.scen [-p agents:=16]
        [-p move_s:=1.0] [-p max_steps:=256] [-p results:=R.json] [-p start_timeout_s:=120]

One node `pico_monitor`: /map (latched) out at once; /agv_<id>/exec of every AGV and /pico/reports
in. Once every bridge has sent a state and every agent a report (or start_timeout_s has passed),
it publishes the goals (latched, /agv_<id>/goal): the episode begins then (t0, ROS time). It ends
when every AGV is idle on its goal (success) or after max_steps * move_s seconds; the results file
(the sim node's layout: config, episodes, topics) is written then, or on SIGINT with
"complete": false, and the node exits.

With `lifelong:=true` the monitor runs the task system of `pico eval --async --lifelong`
(sim.lifelong.TaskBoard, from `lorr` or generated goals on map + scen seeded by `seed`; `assigner`,
`reveal`, `max_working`, `swap_tasks`, `redispatch` as there): on each AGV's arrival, and for an
AGV that has rested a move duration off its errand (trades and handovers), it publishes the goals that changed, each
agent's numbered in the pose's tick field (0 first, then 1, 2, ...; an agent takes the highest),
and the run lasts max_steps * move_s seconds; the record holds the task metrics.
"""
from __future__ import annotations

import dataclasses
import signal
import sys
import time
from dataclasses import dataclass

from pico_msgs_py import CellPose, ExecState, Expect, GridMap, PeerReport, auth
from pico_msgs_py.bridge import BRIDGE_SENDER
from pico_msgs_py.cdr import read_multiarray
from pico_msgs_py.counts import TopicCounts, receive
from pico_ros.fleet_watch import FleetWatch
from pico_ros.params import ParamError, coerce, command_line_parameters


@dataclass(frozen=True)
class MonitorConfig:
    map: str = ""
    scen: str = ""
    agents: int = 0              # the scen's first N (0: all)
    move_s: float = 1.0          # nominal move duration (MS = makespan_s / move_s; the time limit)
    max_steps: int = 256         # the episode's limit: max_steps * move_s seconds
    resolution: float = 1.0
    results: str = ""
    start_timeout_s: float = 120.0
    fleet_key_file: str = ""
    seed: int = 0                # reported (the run's seed)
    ready_file: str = ""         # written once the DDS participant exists (pico_ros.fleet_run)
    lifelong: bool = False       # a task stream (module docstring); map + scen give the starts
    lorr: str = ""               # its LoRR instance (else generated goals on map, seeded by seed)
    assigner: str = ""           # "": the defaults of pico eval --lifelong
    reveal: str = ""
    max_working: float = 0.0     # sim.lifelong.TaskRules: the cap,
    swap_tasks: bool = False     # trades between neighbours,
    redispatch: bool = False     # handovers to idle AGVs (pico_ros.fleet_watch.FleetWatch.check_stood)

    def __post_init__(self):
        if not (self.map and self.scen):
            raise ParamError("map and scen are required")
        if not self.lifelong and (self.lorr or self.max_working or self.swap_tasks or self.redispatch):
            raise ParamError("lorr, max_working, swap_tasks and redispatch are for lifelong runs (lifelong:=true)")
        if self.move_s <= 0 or self.max_steps < 1 or self.resolution <= 0 or self.start_timeout_s < 0:
            raise ParamError("move_s, max_steps and resolution must be > 0, start_timeout_s >= 0")


class MonitorNode:
    def __init__(self, cfg: MonitorConfig, context=None):
        from nav_msgs.msg import OccupancyGrid
        from geometry_msgs.msg import PoseStamped
        from rclpy.node import Node
        from std_msgs.msg import Float32MultiArray

        from pico_msgs_py import topics as t
        from sim.movingai import load_instance

        self.cfg, self.t = cfg, t
        self.inst = load_instance(cfg.map, cfg.scen, cfg.agents or None)
        self.n = self.inst.n_agents
        self.board = lifelong_board(cfg, self.inst) if cfg.lifelong else None
        self.node = Node("pico_monitor", context=context)
        self.verifier = auth.Verifier(auth.key_from(cfg.fleet_key_file))
        self.fleet = auth.Fleet(self.n)
        self.counts = TopicCounts()
        gmap = GridMap(self.inst.grid, cfg.resolution, 0)
        self.frame = gmap.frame
        self.pub_map = self.node.create_publisher(OccupancyGrid, t.MAP, t.LATCHED_QOS)
        self.pub_map.publish(gmap.to_msg())
        self.pub_goal = [self.node.create_publisher(PoseStamped, t.goal_topic(i), t.LATCHED_QOS) for i in range(self.n)]
        self.early: dict[int, ExecState] = {}   # the newest state of each AGV before the episode
        self.reporters: set[int] = set()
        self.watch: FleetWatch | None = None
        self.t_created, self.t0_wall = time.monotonic(), None
        for i in range(self.n):
            self.node.create_subscription(Float32MultiArray, t.exec_topic(i), lambda raw, i=i: self._on_exec(i, raw),
                                          t.EXEC_QOS, raw=True)
        self.node.create_subscription(Float32MultiArray, t.REPORTS, self._on_report, t.SHARED_QOS, raw=True)
        self.stop_requested = False

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _on_exec(self, agent: int, raw: bytes) -> None:
        topic = self.t.exec_topic(agent)

        def handle(b):
            m = self.verifier.open(read_multiarray(b), topic, {BRIDGE_SENDER})[1]
            st = ExecState.from_msg(m, Expect(agent=agent, shape=self.inst.grid.shape))
            if self.watch is None:
                old = self.early.get(agent)
                if old is None or st.stamp_s >= old.stamp_s:
                    self.early[agent] = st
            else:
                self.watch.on_exec(st)
                self._publish_goals(self.watch.take_new_goals())
        receive(self.counts, topic, handle, raw, self.node.get_logger().warning)

    def _publish_goals(self, goals: dict) -> None:
        """Each agent's goals are numbered in the pose's tick (FleetWatch.numbered): an agent takes
        the highest number it has heard, so a late or repeated one changes nothing."""
        for i, (r, c), number in self.watch.numbered(goals):
            self.pub_goal[i].publish(CellPose(r, c, number).to_msg(self.frame))

    def _on_report(self, raw: bytes) -> None:
        def handle(b):
            sender, m = self.verifier.open(read_multiarray(b), self.t.REPORTS, self.fleet)
            r = PeerReport.from_msg(m, Expect(n_agents=self.n, shape=self.inst.grid.shape))
            if sender is not None and sender != str(r.agent):
                return "spoofed"
            self.reporters.add(r.agent)
            if self.watch is not None:
                self.watch.on_claims(r.agent, r.claims)
        receive(self.counts, self.t.REPORTS, handle, raw, self.node.get_logger().warning)

    def _start(self) -> None:
        """Publish the goals: the episode begins."""
        t0 = self.now()
        self.watch = FleetWatch(self.inst.goals.tolist(), t0, self.cfg.move_s, self.board, self.inst.starts)
        for st in self.early.values():
            self.watch.on_exec(st)
        self.watch.start()
        self.watch.take_new_goals()  # (all of them go out now)
        self._publish_goals(dict(enumerate(map(tuple, self.watch.goals))))
        self.t0_wall = time.monotonic()
        missing = sorted(set(range(self.n)) - set(self.early)), sorted(set(range(self.n)) - self.reporters)
        if missing[0] or missing[1]:
            self.node.get_logger().warning(f"starting without the bridges {missing[0]} and agents {missing[1]}")

    def run(self, executor) -> int:
        limit = self.cfg.max_steps * self.cfg.move_s
        while not self.stop_requested:
            executor.spin_once(timeout_sec=0.05)
            if self.watch is None:
                ready = len(self.early) == self.n and len(self.reporters) == self.n
                if ready or time.monotonic() - self.t_created > self.cfg.start_timeout_s:
                    self._start()
            elif self.watch.t_done is not None or self.now() - self.watch.t0 > limit:  # (lifelong: no t_done)
                self._write(complete=True)
                return 0
            else:
                self.watch.check_stood(self.now() - self.watch.t0)
                self._publish_goals(self.watch.take_new_goals())
        self._write(complete=False)
        return 130

    def _write(self, complete: bool) -> None:
        if not self.cfg.results:
            return
        from pico_ros.files import write_json

        episodes = []
        if self.watch is not None:
            end = min(self.now() - self.watch.t0, self.cfg.max_steps * self.cfg.move_s)
            rec = self.watch.record(t_end=end, max_steps=self.cfg.max_steps, complete=complete)
            rec.update(episode=0, rules="async", max_steps=self.cfg.max_steps, n_agents=self.n, lifelong=self.cfg.lifelong,
                       ros={"wall_s": round(time.monotonic() - self.t0_wall, 3), "missing_commands": 0})
            episodes.append(rec)
        write_json(self.cfg.results, {"node": "pico_monitor",
                                      "config": {**dataclasses.asdict(self.cfg), "rules": "async"},
                                      "episodes": episodes, "topics": self.counts.as_dict()})


def lifelong_board(cfg: MonitorConfig, inst):
    """The TaskBoard of `pico eval --async --lifelong` for this run (its starts must be inst's)."""
    import numpy as np

    from sim.lifelong import TaskRules, make_lifelong_env

    env = make_lifelong_env(cfg.lorr or None, cfg.map, cfg.scen, cfg.agents or None, cfg.seed, cfg.max_steps,
                            assigner=cfg.assigner or None, reveal=cfg.reveal or None,
                            tasks=TaskRules(cfg.max_working, cfg.swap_tasks, cfg.redispatch))
    if not np.array_equal(env.instances[0].starts, inst.starts):
        raise ParamError(f"the starts of {cfg.lorr} are not those of {cfg.scen}")
    return env.board


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.experimental.events_executor import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from pico_ros.env import init_ros

    args = list(sys.argv if argv is None else argv)
    mon, stopped = None, []

    def stop(*_):
        stopped.append(1)
        if mon is not None:
            mon.stop_requested = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    init_ros(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        values = command_line_parameters("pico_monitor_params")
        from pico_ros.files import mark_ready

        mark_ready(values.get("ready_file", ""))
        try:
            mon = MonitorNode(coerce(MonitorConfig, values, ParamError))
        except (ParamError, ValueError, OSError) as e:
            print(f"pico-monitor: {e}", file=sys.stderr)
            return 2
        mon.stop_requested = bool(stopped)
        ex = EventsExecutor()
        ex.add_node(mon.node)
        rc = mon.run(ex)
        ex.remove_node(mon.node)
        return rc
    finally:
        if mon is not None:
            mon.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
