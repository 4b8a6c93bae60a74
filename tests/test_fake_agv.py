"""The fake AGV's motion model (pico_ros.fake_agv): exact seeded moves, stalls, refusals; poses
always on the way between two adjacent free cells; and the bridge contract's messages."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pico_msgs_py as pm
from pico_msgs_py.bridge import AgvPose, ExecState, refusal, segment_offset
from pico_ros.fake_agv import FakeAgv, FakeAgvConfig, FakeAgvError

GRID = np.zeros((3, 4), bool)
GRID[1, 1] = True
FRAME = pm.GridFrame(3, 4, 0.5)


def test_a_plain_move_is_linear_and_ends_idle_with_the_next_tick():
    a = FakeAgv(FakeAgvConfig(id=3, row=0, col=0, move_s=2.0), GRID)
    assert a.state(5.0) == ExecState(3, 0, "idle", 0, 0, 0, 0, 5, 0)
    assert a.command(0, (0, 1), 10.0) == "none"
    assert a.state(10.5) == ExecState(3, 0, "moving", 0, 0, 0, 1, 10, 500000000)
    assert a.position(10.5) == (0.0, 0.25)
    p = a.pose(10.5, FRAME)  # x east = (col + 0.5) r, y north = (H - row - 0.5) r, heading east
    assert (p.x, p.y, p.yaw, p.sec, p.nanosec) == (0.375, 1.25, 0.0, 10, 500000000)
    assert a.state(12.0) == ExecState(3, 1, "idle", 0, 1, 0, 1, 12, 0)
    assert a.arrivals == [((0, 1), 12.0)] and a.moves == 1
    a.command(1, (1, 1), 13.0)  # south: an obstacle
    assert (a.refused, a.why, a.cell) == (1, "blocked", (0, 1))
    a.command(1, (0, 0), 13.0)  # west, heading pi
    assert a.pose(13.0, FRAME).yaw == pytest.approx(math.pi)


def test_seeded_jitter_and_stall_have_exact_values():
    """default_rng([0, 3]).random(4) = [0.89497, 0.86041, 0.32137, 0.31687]: duration 1 + 0.2 (2 u0 - 1),
    a stall (u1 < 0.9) after the fraction u2 of the way, for (1 - u3) * 2 s."""
    cfg = FakeAgvConfig(id=3, row=0, col=0, move_s=1.0, jitter_s=0.2, stall_prob=0.9, stall_max_s=2.0, seed=0)
    a = FakeAgv(cfg, GRID)
    a.command(0, (0, 1), 10.0)
    m = a.move
    assert (m.duration, m.stall_at, m.stall_s) == pytest.approx((1.1579890963159354, 0.32137482233751336,
                                                                 1.3662507829346535), abs=1e-12)
    t_stall = 10.0 + m.duration * m.stall_at
    assert a.state(t_stall - 0.01).state == "moving"
    assert a.state(t_stall + 0.01).state == "stalled" and a.position(t_stall + 1.0) == pytest.approx((0.0, m.stall_at))
    assert a.state(t_stall + m.stall_s + 0.01).state == "moving"
    assert a.state(m.end - 1e-9).state == "moving" and a.state(m.end).state == "idle"
    assert m.end == pytest.approx(10.0 + 1.1579890963159354 + 1.3662507829346535)
    # the same seed and id: the same moves; another id: others
    b = FakeAgv(cfg, GRID)
    b.command(0, (0, 1), 10.0)
    assert b.move == m
    c = FakeAgv(FakeAgvConfig(**{**cfg.__dict__, "id": 4}), GRID)
    c.command(0, (0, 1), 10.0)
    assert c.move.duration != m.duration


def test_a_fault_stops_the_robot_on_its_way_for_good():
    """The same draws as above with fault_prob 0.9 (u1 = 0.86 < 0.9): at the fraction u2 of the way it
    is in fault, holding both cells, and refuses every command (busy)."""
    cfg = FakeAgvConfig(id=3, row=0, col=0, move_s=1.0, jitter_s=0.2, fault_prob=0.9, seed=0)
    a = FakeAgv(cfg, GRID)
    a.command(0, (0, 1), 10.0)
    t_fault = 10.0 + 1.1579890963159354 * 0.32137482233751336
    assert a.state(t_fault - 0.01).state == "moving"
    s = a.state(t_fault + 100.0)
    assert (s.state, s.held, s.tick) == ("fault", ((0, 0), (0, 1)), 0)
    assert a.position(t_fault + 100.0) == pytest.approx((0.0, 0.32137482233751336))
    assert a.command(1, (0, 0), t_fault + 101.0) == "busy" and not a.advance(1e9)
    with pytest.raises(FakeAgvError):
        FakeAgvConfig(stall_prob=0.6, fault_prob=0.5)


def test_refusals_are_counted_with_their_reason_and_a_stay_is_a_tick():
    a = FakeAgv(FakeAgvConfig(id=0, row=0, col=0, move_s=1.0), GRID)
    assert a.command(0, (0, 0), 1.0) == "none" and a.tick == 1  # stay: done at once
    assert a.command(0, (0, 1), 1.0) == "stale"                 # tick 0 is done
    assert a.command(1, (0, 2), 1.0) == "non_adjacent"
    assert a.command(1, (-1, 0), 1.0) == "off_map"
    assert a.command(1, (1, 0), 1.0) == "none"
    assert a.command(2, (2, 0), 1.5) == "busy"                  # still on its way
    assert (a.refused, a.why) == (4, "busy")
    assert a.state(1.5) == ExecState(0, 1, "moving", 0, 0, 1, 0, 1, 500000000, 4, "busy")
    assert refusal(GRID, (0, 1), (1, 1)) == "blocked" and refusal(GRID, (0, 1), (0, 4)) == "off_map"


def test_config_and_start_errors():
    for bad in ({"move_s": 0.0}, {"stall_prob": 1.5}, {"jitter_s": float("nan")}, {"row": -1}):
        with pytest.raises(FakeAgvError):
            FakeAgvConfig(**bad)
    with pytest.raises(FakeAgvError, match="not a free cell"):
        FakeAgv(FakeAgvConfig(row=1, col=1), GRID)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**16), cells=st.lists(st.booleans(), min_size=20, max_size=20),
       cmds=st.lists(st.tuples(st.integers(-1, 5), st.integers(-1, 5), st.floats(0.0, 1.5)), min_size=1, max_size=30),
       jitter=st.floats(0.0, 0.9), stall=st.floats(0.0, 0.8), fault=st.sampled_from([0.0, 0.1]))
def test_the_robot_is_always_on_the_way_between_two_adjacent_free_cells(seed, cells, cmds, jitter, stall, fault):
    grid = np.array(cells).reshape(4, 5)
    grid[0, 0] = False
    a = FakeAgv(FakeAgvConfig(id=1, move_s=1.0, jitter_s=jitter, stall_prob=stall, stall_max_s=1.0, fault_prob=fault,
                              seed=seed), grid)
    frame = pm.GridFrame(4, 5, 1.0)
    t, refused = 0.0, 0
    for r, c, dt in cmds:
        refused += a.command(a.tick, (r, c), t) != "none"
        for k in range(5):
            now = t + dt * k / 4
            s = a.state(now)
            assert not grid[s.cell] and not grid[s.dest]
            assert s.dest == s.cell if s.state == "idle" else abs(s.dest[0] - s.row) + abs(s.dest[1] - s.col) == 1
            pose = a.pose(now, frame)
            assert segment_offset(pose, frame, s.cell, s.dest) < 1e-9
            rr, cc = a.position(now)
            assert not grid[int(math.floor(rr + 1e-9)), int(math.floor(cc + 1e-9))]
            assert not grid[int(math.ceil(rr - 1e-9)), int(math.ceil(cc - 1e-9))]
        t += dt
    assert a.refused == refused  # every refusal counted


# --- the contract's messages --------------------------------------------------------------------


def test_exec_state_round_trips_and_rejects_what_the_contract_forbids():
    from pico_msgs_py.cdr import read_multiarray

    s = ExecState(3, 12, "moving", 4, 5, 4, 6, 17, 500000000, 2, "non_adjacent")
    assert s.to_msg().layout.dim[0].label == ("pico.exec/1 agent=3 tick=12 state=moving row=4 col=5 dest_row=4 "
                                              "dest_col=6 sec=17 nanosec=500000000 refused=2 why=non_adjacent")
    assert ExecState.from_msg(read_multiarray(s.to_bytes())) == s == ExecState.from_msg(s.to_msg())
    assert s.held == ((4, 5), (4, 6)) and ExecState(0, 0, "idle", 1, 1).held == ((1, 1),)
    for bad in (dict(state="idle", dest_row=4, dest_col=6), dict(state="moving", dest_row=5, dest_col=6),
                dict(state="flying"), dict(why="tired"), dict(nanosec=10**9), dict(refused=-1)):
        args = dict(agent=3, tick=12, state="moving", row=4, col=5, dest_row=4, dest_col=6)
        args.update(bad)
        with pytest.raises(pm.SchemaError):
            ExecState(**args)
    with pytest.raises(pm.SpoofError):
        ExecState.from_msg(s.to_msg(), pm.Expect(agent=2))
    with pytest.raises(pm.RangeError):
        ExecState.from_msg(s.to_msg(), pm.Expect(shape=(4, 10)))
    m = s.to_msg()
    m.layout.dim[0].label = m.layout.dim[0].label.replace("pico.exec/1", "pico.exec/2")
    with pytest.raises(pm.VersionError):
        ExecState.from_msg(m)


def test_agv_pose_checks_frame_plane_and_map():
    p = AgvPose.at(FRAME, 1, 2.5, 0.5, 3.25)
    msg = p.to_msg()
    assert AgvPose.from_msg(msg, FRAME) == p and segment_offset(p, FRAME, (1, 2), (1, 3)) == 0.0
    assert segment_offset(AgvPose.at(FRAME, 1.2, 2, 0, 0), FRAME, (1, 2)) == pytest.approx(0.2)
    for field, value, err in (("frame", "odom", pm.MalformedError), ("z", 0.5, pm.RangeError),
                              ("qx", 0.3, pm.RangeError), ("x", float("nan"), pm.NonFiniteError),
                              ("x", 9.0, pm.RangeError)):
        m = p.to_msg()
        if field == "frame":
            m.header.frame_id = value
        elif field == "z":
            m.pose.position.z = value
        elif field == "qx":
            m.pose.orientation.x = value
        else:
            m.pose.position.x = value
        with pytest.raises(err):
            AgvPose.from_msg(m, FRAME)
    # the sim's cell-centre poses (pico.pose/1) are valid bridge poses too
    cp = pm.CellPose(2, 3, 7).to_msg(FRAME)
    q = AgvPose.from_msg(cp, FRAME)
    assert (q.cell_coords(FRAME), q.sec) == ((2.0, 3.0), 7)


def test_commands_name_the_next_cell():
    c = pm.Command.move(3, 12, (4, 5), 2)
    assert (c.row, c.col, c.action_from((4, 5))) == (5, 5, 2)
    assert pm.Command.move(3, 12, (4, 5), 0) == pm.Command(3, 12, 4, 5)
