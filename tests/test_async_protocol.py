"""The asynchronous ROS agent's protocol (pico_ros/async_protocol.py, no rclpy): the report on the
wire, holding a cell before the command goes, what silence and loss do, the bridge's answers; the
monitor's metrics from exec states (pico_ros/fleet_watch.py); and a virtual fleet of fake AGVs with
the shipped model (pico_ros/virtual_fleet.py)."""
import numpy as np
import pytest

from models.async_agents import Said
from pico_msgs_py import Command, ExecState, PeerReport, RangeError, auth
from pico_msgs_py.bridge import BRIDGE_SENDER
from pico_msgs_py.cdr import read_multiarray
from pico_ros.async_protocol import CLAIMING, DRIVING, IDLE_AT, AsyncBus, AsyncConfig, from_wire, to_wire
from pico_ros.fleet_watch import FleetWatch
from sim.holding import Report

GRID = np.zeros((3, 4), bool)
GRID[1, 1] = True


def test_report_round_trips_with_its_payload_and_rejects_what_the_rule_forbids():
    said = Said((2, 3), 1.5, 1, np.array([0.25, -1.0], np.float32), np.array([3.0, 4.0], np.float32), 2)
    r = Report(4, 9, 17.5, (0, 2), None, (0, 3), 0.75, 3, {1: 2, 0: 5})
    m = to_wire(r, said)
    assert m.to_msg().layout.dim[0].label == (
        "pico.report/1 agent=4 seq=9 sec=17 nanosec=500000000 row=0 col=2 dest_row=-1 dest_col=-1 claim_row=0 "
        "claim_col=3 claims=3 acks=0,5,1,2 decided=1 goal_row=2 goal_col=3 role=head waiting=2 head=1 dim=2")
    back, bsaid = from_wire(PeerReport.from_msg(read_multiarray(m.to_bytes())))
    assert back == r and bsaid.goal == (2, 3) and bsaid.role == 1 and bsaid.waiting == 2 and bsaid.priority == 1.5
    assert bsaid.message.tolist() == [0.25, -1.0] and bsaid.cast.tolist() == [3.0, 4.0]
    plain, none = from_wire(PeerReport.from_msg(to_wire(Report(4, 0, 1.0, (1, 1), (1, 2)), None).to_msg()))
    assert (plain.cell, plain.dest, plain.claim, plain.acks, none) == ((1, 1), (1, 2), None, {}, None)
    with pytest.raises(RangeError):
        PeerReport(4, 0, 1, 0, (1, 1), (1, 2), (1, 0))  # a claim while driving
    with pytest.raises(RangeError):
        PeerReport(4, 0, 1, 0, (1, 1), (3, 3))  # a destination that is not next to the cell
    with pytest.raises(RangeError):
        PeerReport(4, 0, 1, 0, (1, 1), acks=((2, 0), (1, 0)))  # acks out of order


class Script:
    """A decider that plays a list of actions per agent (then stays), precedence = 1 / (1 + id)."""

    view_radius = 5

    def __init__(self, plan):
        self.plan, self.views = {i: list(a) for i, a in plan.items()}, []

    def set_map(self, grid):
        pass

    def join(self, agent, start, goal, rng):
        pass

    def decide(self, agent, cell, goal, view):
        self.views.append((agent, [j for j, _, _ in view]))
        todo = self.plan.get(agent, [])
        return (todo.pop(0) if todo else 0), 1.0 / (1 + agent), None

    def settled(self, agent, action, view):
        pass


def _bus(plan, n, ids=None, loss=0.0, key=None):
    sent, cmds = [], []
    bus = AsyncBus(AsyncConfig(n, move_s=1.0, min_move_s=0.8, beat_s=0.25, patience_s=1.0, loss=loss),
                   ids if ids is not None else range(n), Script(plan), sent.append,
                   lambda i, raw: cmds.append((i, raw)), key)
    bus.set_map(GRID)
    return bus, sent, cmds


def _idle(i, cell, t, tick=0, refused=0, why="none"):
    sec = int(t)
    return ExecState(i, tick, "idle", *cell, *cell, sec, int(round((t - sec) * 1e9)), refused, why)


def _start(bus, cells, goals, t=0.0):
    for i, c in cells.items():
        bus.agents[i].on_goal(goals[i])
        bus.receive_exec(i, _idle(i, c, t).to_msg(), t)


def _commands(cmds):
    return [(i, (c.tick, c.row, c.col)) for i, c in ((i, Command.from_msg(read_multiarray(raw, "u1"))) for i, raw in cmds)]


def test_two_agents_contend_for_a_cell_the_higher_precedence_holds_it_and_drives():
    # agent 0 at (0, 0) and agent 1 at (0, 2) both move into (0, 1): 0 east (action 1), 1 west (3)
    bus, sent, cmds = _bus({0: [1], 1: [3]}, 2)
    _start(bus, {0: (0, 0), 1: (0, 2)}, {0: (0, 1), 1: (0, 1)})
    bus.poll(0.0)  # each decides and claims; 0 waits for 1's answer, then holds it
    bus.poll(0.02)
    a0, a1 = bus.agents[0], bus.agents[1]
    assert (a0.phase, a1.phase) == (DRIVING, CLAIMING) and a1.blocked_by == (0, "taken")
    assert _commands(cmds) == [(0, (0, 0, 1))]  # the bridge's tick 0, the next cell (0, 1)
    assert a0.holder.dest == (0, 1) and a1.holder.claim_cell == (0, 1)
    bus.poll(1.0)  # agent 1's patience is over: withdrawn, it decides again (the script: stay)
    assert a1.phase == IDLE_AT and a1.counters["withdrawn_taken"] == 1 and a1.holder.claim_cell is None
    moving = ExecState(0, 0, "moving", 0, 0, 0, 1, 0, 10**8)
    bus.receive_exec(0, moving.to_msg(), 0.1)
    assert a0.phase == DRIVING
    bus.receive_exec(0, _idle(0, (0, 1), 1.1, tick=1).to_msg(), 1.1)
    assert a0.phase == IDLE_AT and a0.holder.cell == (0, 1) and a0.holder.dest is None
    assert a0.counters["arrivals"] == 1 and a0.counters["moves"] == 1
    bus.poll(1.1)  # its report: on (0, 1), the cell it left free
    last = [m for m in (PeerReport.from_msg(read_multiarray(raw)) for raw in sent) if m.agent == 0][-1]
    assert (last.cell, last.dest, last.claims) == ((0, 1), None, 1)


def test_an_agent_never_heard_blocks_every_claim():
    bus, _, cmds = _bus({0: [1]}, 3, ids=[0, 1])  # agent 2 (another process) never speaks
    _start(bus, {0: (0, 0), 1: (2, 3)}, {0: (0, 1), 1: (2, 3)})
    for k in range(6):
        bus.poll(0.2 * k)
    a0 = bus.agents[0]
    assert cmds == [] and a0.counters["withdrawn_never_heard"] == 1 and a0.counters["claims"] == 1


def test_a_silent_neighbour_blocks_more_cells_the_longer_it_is_silent():
    bus, _, cmds = _bus({0: [1]}, 2, ids=[0])
    _start(bus, {0: (0, 0)}, {0: (0, 1)})
    far = to_wire(Report(1, 0, 0.0, (2, 3), None, None, 0.0, 0, {0: 0}), None).to_bytes()
    assert bus.receive_report(far) == "accepted"
    bus.poll(0.0)  # heard at t = 0 three cells from (0, 1): reach 1, it cannot be there
    assert _commands(cmds) == [(0, (0, 0, 1))]
    bus2, _, cmds2 = _bus({0: [1]}, 2, ids=[0])
    _start(bus2, {0: (0, 0)}, {0: (0, 1)}, t=2.5)
    bus2.receive_report(far)
    bus2.poll(2.5)  # the same report, 2.5 s old: reach 1 + 2.5 // 0.8 = 4 cells: it could be on (0, 1)
    assert cmds2 == [] and bus2.agents[0].blocked_by == (1, "no answer")


def test_lost_reports_are_never_permission():
    bus, _, cmds = _bus({0: [1], 1: [0]}, 2, loss=1.0)  # every report lost, also between local agents
    _start(bus, {0: (0, 0), 1: (0, 2)}, {0: (0, 1), 1: (0, 2)})
    for k in range(6):
        bus.poll(0.25 * k)
    assert cmds == [] and bus.agents[0].counters["withdrawn_never_heard"] == 1 and bus.lost[0] > 0


def test_a_refused_move_is_cancelled_and_a_silent_bridge_gets_no_command():
    bus, _, cmds = _bus({0: [1, 1]}, 1)
    _start(bus, {0: (0, 0)}, {0: (0, 1)})
    bus.poll(0.0)
    a = bus.agents[0]
    assert a.phase == DRIVING and _commands(cmds) == [(0, (0, 0, 1))]
    bus.receive_exec(0, _idle(0, (0, 0), 0.05, refused=1, why="blocked").to_msg(), 0.05)
    assert a.phase == IDLE_AT and a.holder.cell == (0, 0) and a.holder.dest is None and a.counters["refused_blocked"] == 1
    bus.poll(4.0)  # its bridge silent for 3.95 s (> TIMEOUT_S): no decision
    assert a.counters["bridge_silent"] == 1 and len(cmds) == 1


def test_an_unanswered_or_stale_command_is_sent_again_with_the_bridge_tick():
    bus, _, cmds = _bus({0: [1]}, 1)
    _start(bus, {0: (0, 0)}, {0: (0, 1)})
    bus.poll(0.0)
    bus.receive_exec(0, _idle(0, (0, 0), 0.5).to_msg(), 0.5)  # a heartbeat, still idle on its cell
    bus.poll(0.9)
    assert len(cmds) == 1
    bus.poll(1.0)
    assert _commands(cmds) == [(0, (0, 0, 1)), (0, (0, 0, 1))] and bus.agents[0].counters["cmd_resent"] == 1
    bus.receive_exec(0, _idle(0, (0, 0), 1.2, tick=4, refused=1, why="stale").to_msg(), 1.2)
    a = bus.agents[0]
    assert a.phase == DRIVING and a.holder.dest == (0, 1)  # not for good: it still holds both cells
    bus.poll(2.0)
    assert _commands(cmds)[-1] == (0, (4, 0, 1)) and a.counters["cmd_resent"] == 2


def test_sealed_reports_and_exec_states_only():
    key = bytes(range(32))
    bus, sent, _ = _bus({}, 3, ids=[0], key=key)
    r = to_wire(Report(1, 0, 0.0, (2, 3)), None).to_bytes()
    assert bus.receive_report(r) == "no_tag"
    assert bus.receive_report(auth.Signer(key, "1").seal_bytes(r, "/pico/reports")) == "accepted"
    assert bus.receive_report(auth.Signer(key, "2").seal_bytes(r, "/pico/reports")) == "spoofed"  # 2 sends 1's
    st = _idle(0, (0, 0), 0.0).to_bytes()
    assert bus.receive_exec(0, st, 0.0) == "no_tag"
    assert bus.receive_exec(0, auth.Signer(key, "0").seal_bytes(st, "/agv_0/exec"), 0.0) == "foreign_sender"
    assert bus.receive_exec(0, auth.Signer(key, BRIDGE_SENDER).seal_bytes(st, "/agv_0/exec"), 0.0) == "accepted"
    bus.poll(0.0)
    assert auth.Verifier(key).open(read_multiarray(sent[-1]), "/pico/reports", {"0"})[0] == "0"


def test_fleet_watch_turns_exec_states_into_occupancy_and_ends_on_every_goal():
    w = FleetWatch([(0, 1), (2, 3)], t0=100.0, move_s=1.0)
    w.on_exec(_idle(0, (0, 0), 99.0))  # before the episode: from 0
    w.on_exec(_idle(1, (2, 3), 100.5))
    w.on_exec(ExecState(0, 0, "moving", 0, 0, 0, 1, 101, 0))
    w.on_exec(ExecState(0, 0, "stalled", 0, 0, 0, 1, 101, 500000000))
    w.on_exec(_idle(0, (0, 0), 100.9))  # older than the newest: ignored
    assert w.t_done is None
    assert w.on_exec(_idle(0, (0, 1), 102.25, tick=1)) is True
    w.on_claims(0, 2)
    rec = w.record()
    assert rec["occupancy"] == [[[0, 0, 0.0, 2.25], [1, 0, 1.0, 2.25]], [[3, 2, 0.0, 2.25]]]
    assert (rec["SR"], rec["MS"], rec["makespan_s"], rec["moves"], rec["TM"], rec["SOC"]) == (100.0, 2.25, 2.25, 1, 2, 2.75)
    assert (rec["VC"], rec["SW"], rec["NM"], rec["complete"]) == (0, 0, 0, True)


def test_fleet_watch_counts_a_collision_of_two_bridges():
    w = FleetWatch([(0, 1), (0, 2)], t0=0.0)
    w.on_exec(_idle(0, (0, 0), 0.0))
    w.on_exec(_idle(1, (0, 2), 0.0))
    w.on_exec(ExecState(0, 0, "moving", 0, 0, 0, 1, 1, 0))
    w.on_exec(ExecState(1, 0, "moving", 0, 2, 0, 1, 1, 200000000))  # both drive into (0, 1)
    rec = w.record(t_end=3.0, complete=True)
    assert (rec["SR"], rec["VC"], rec["SW"], rec["makespan_s"]) == (0.0, 1, 0, 3.0)


def test_a_virtual_fleet_of_fake_agvs_with_the_shipped_model_finishes_without_conflicts():
    import torch

    from models.async_agents import make_agents
    from pico_ros.fake_agv import FakeAgvConfig
    from pico_ros.virtual_fleet import run_virtual
    from sim.movingai import load_instance
    from sim.occupancy import overlaps
    from sim.paths import benchmarks_dir

    torch.set_num_threads(1)
    m = benchmarks_dir() / "20x20/8agents_density0.1/id00.map"
    inst = load_instance(m, m.with_suffix(".scen"))
    robot = FakeAgvConfig(move_s=1.0, jitter_s=0.2, stall_prob=0.1, stall_max_s=2.0, seed=0)
    rec, buses = run_virtual(inst, make_agents({"preset": "fleet"}), AsyncConfig(8, loss=0.05), robot,
                             [[0, 1, 2], [3, 4, 5, 6, 7]], 120.0, dt=0.02, key=bytes(range(32)))
    assert (rec["SR"], rec["VC"], rec["SW"]) == (100.0, 0, 0) and overlaps(rec["occupancy"]) == []
    assert (rec["makespan_s"], rec["moves"], rec["commands"]) == (25.68, 117, 117)
    assert sum(b.lost[i] for b in buses for i in b.agents) > 0


def _line_board(tasks, starts):
    from sim.lifelong import TaskBoard
    from sim.tasks import ListStream, make_assigner

    board = TaskBoard(np.zeros((1, 6), bool), len(starts), ListStream(tasks, 1, wrap=False), make_assigner("fifo"))
    board.reset(np.array(starts))
    return board


def test_fleet_watch_lifelong_hands_out_the_next_errand_on_arrival():
    """The monitor's side: an AGV reported idle on its errand has done it; the next task's errand
    waits in new_goals to be published; there is no success, the record holds the task metrics."""
    board = _line_board([[(0, 1)], [(0, 3)]], [(0, 0)])
    w = FleetWatch([(0, 0)], t0=10.0, move_s=1.0, board=board, starts=[(0, 0)])
    assert w.goals == [(0, 1)] and w.take_new_goals() == {}
    w.on_exec(_idle(0, (0, 0), 10.0))
    assert w.take_new_goals() == {}  # idle where it started: nothing changes
    w.on_exec(ExecState(0, 0, "moving", 0, 0, 0, 1, 10, 500000000))
    assert w.on_exec(_idle(0, (0, 1), 11.5, tick=1)) is False  # lifelong: never done
    assert w.take_new_goals() == {0: (0, 3)} and w.goals == [(0, 3)]
    rec = w.record(t_end=20.0, complete=True)
    assert (rec["tasks_finished"], rec["errands_finished"], rec["steps"], rec["longest_wait"]) == (1, 1, 20, 18)
    assert "SR" not in rec and rec["complete"] is True and rec["VC"] == 0


def test_fleet_watch_lifelong_does_an_errand_on_the_agvs_own_cell_at_once():
    board = _line_board([[(0, 0)], [(0, 1)], [(0, 1)], [(0, 4)]], [(0, 0)])
    w = FleetWatch([(0, 0)], t0=0.0, move_s=1.0, board=board, starts=[(0, 0)])
    w.start()  # the first errand is its start cell
    assert w.take_new_goals() == {0: (0, 1)} and board.log == [(0, 0, 0, 0)]
    w.on_exec(_idle(0, (0, 0), 0.0))
    w.on_exec(ExecState(0, 0, "moving", 0, 0, 0, 1, 0, 500000000))
    w.on_exec(_idle(0, (0, 1), 1.5, tick=1))  # the next task's errand is where it stands: done too
    assert board.log == [(0, 0, 0, 0), (1, 0, 1, 0), (1, 0, 2, 0)] and w.take_new_goals() == {0: (0, 4)}


def test_fleet_watch_hands_the_task_of_an_agv_resting_a_move_duration_to_a_nearer_idle_one():
    """Handovers on the monitor's side: AGV 0 holds the task (the cap is 1), 6 cells from its
    errand; idle AGV 1 stands 1 cell from it. Rest shorter than a move duration is no stand; at
    1.0 s AGV 0 has rested one, the task goes to AGV 1 and both new goals wait to be published;
    the rest counts again from that check."""
    from sim.lifelong import TaskBoard, TaskRules
    from sim.tasks import ListStream, make_assigner

    starts = [(0, 0), (0, 5)]
    board = TaskBoard(np.zeros((1, 8), bool), 2, ListStream([[(0, 6)], [(0, 3)]], 1, wrap=False),
                      make_assigner("fifo"), tasks=TaskRules(max_working=1 / 8, redispatch=True))
    board.reset(np.array(starts))
    w = FleetWatch([(0, 0)] * 2, t0=0.0, move_s=1.0, board=board, starts=starts)
    w.start()
    for i, c in enumerate(starts):
        w.on_exec(_idle(i, c, 0.0))
    w.check_stood(0.9)
    assert board.handovers == 0 and w.take_new_goals() == {}
    w.check_stood(1.0)
    assert board.handovers == 1 and w.take_new_goals() == {0: (0, 0), 1: (0, 6)} and board.task.tolist() == [-1, 0]
    assert w.rest_since == [1.0, 1.0]


def test_an_agent_takes_the_highest_numbered_goal():
    bus, _, _ = _bus({}, 1)
    a = bus.agents[0]
    a.on_goal((0, 1))
    a.on_goal((0, 3), 2)
    a.on_goal((0, 2), 1)  # late: an older goal
    a.on_goal((0, 3), 2)  # repeated: nothing new
    assert (a.goal, a.goal_number, a.counters["goal_old"]) == ((0, 3), 2, 1)


def test_a_virtual_lifelong_fleet_runs_its_tasks_without_conflicts():
    """`pico run --async --lifelong`'s pieces on the virtual clock: the monitor's task board hands
    out LoRR tasks on arrival, 12 fake AGVs and the shipped model; tasks get done, no conflict, and
    the run repeats exactly."""
    import torch

    from models.async_agents import make_agents
    from pico_ros.fake_agv import FakeAgvConfig
    from pico_ros.virtual_fleet import run_virtual
    from sim.lifelong import TaskRules, make_lifelong_env
    from sim.occupancy import overlaps
    from sim.paths import shared_dir

    torch.set_num_threads(1)
    lorr = shared_dir() / "benchmarks/lorr2024/warehouse.domain/warehouse_small_r2_100.json"

    def run(rules=TaskRules()):
        env = make_lifelong_env(lorr, agents=12, steps=40, tasks=rules)
        robot = FakeAgvConfig(move_s=1.0, jitter_s=0.2, stall_prob=0.05, stall_max_s=2.0, seed=0)
        return run_virtual(env.instances[0], make_agents({"preset": "fleet"}), AsyncConfig(12), robot,
                           [list(range(6)), list(range(6, 12))], 40.0, dt=0.05, board=env.board)

    rec, buses = run()
    assert rec["errands_finished"] > 0 and rec["steps"] == 40
    assert (rec["VC"], rec["SW"]) == (0, 0) and overlaps(rec["occupancy"]) == []
    assert sum(b.agents[i].goal_number for b in buses for i in b.agents) > 0  # goals came after the first
    again, _ = run()
    assert again == rec
    # with a cap of 4 at work, handovers and trades (FleetWatch.check_stood)
    rules = TaskRules(max_working=4 / 1277, swap_tasks=True, redispatch=True)
    rec, _ = run(rules)
    assert rec["task_handovers"] + rec["task_trades"] > 0 and rec["errands_finished"] > 0
    assert (rec["VC"], rec["SW"]) == (0, 0) and overlaps(rec["occupancy"]) == []
