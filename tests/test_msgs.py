"""pico_msgs_py: every schema through a real, serialized rclpy message, and every rejection."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message

import pico_msgs_py as pm
import std_msgs.msg as std_msgs
from pico_msgs_py import topics
from pico_msgs_py.markers import scene_markers

FRAME = pm.GridFrame(height=4, width=5, resolution=0.5)


def wire(msg):
    """Serialize to CDR bytes and back, as DDS would carry it."""
    return deserialize_message(serialize_message(msg), type(msg))


def obs(**kw):
    fov = np.zeros((4, 11, 11), np.float32)
    fov[0, 5, 5] = fov[3, 0, :] = 1.0
    args = dict(agent=3, episode=1, tick=12, row=4, col=5, fov=fov, goal_vec=[0.6, -0.8, 5.0])
    args.update(kw)
    return pm.Observation(**args)


SAMPLES = [
    obs(),
    pm.Beacon(agent=3, tick=12, row=4, col=5, role="head", priority=0.73, waiting=6),
    pm.ClusterMessage(agent=3, head=7, tick=12, vector=np.linspace(-1, 1, 32)),
    pm.Broadcast(agent=7, tick=12, to=(3, 5, 9), vector=np.arange(32) / 7),
    pm.Command(agent=3, tick=12, row=3, col=5),
    pm.GridMap(np.array([[0, 1, 0, 0, 0], [0, 0, 0, 1, 1], [1, 0, 0, 0, 0], [0, 0, 0, 0, 1]], bool),
               resolution=0.5, tick=40),
    pm.Metrics("pico_sim", episode=2, tick=40, values={"CA": 3, "CR": 0.1, "instance": "a b.map"}),
    pm.Intent(agent=3, tick=12, logits=[2.5, -1.0, 0.25, 3.0, -7.5], priority=-0.375, stuck=True),
    pm.Claim(agent=3, tick=12, row=4, col=5, action=2, priority=-1.625),
    pm.TickPose(agent=3, episode=1, tick=12, row=4, col=5),
    pm.State(agent=3, episode=1, tick=12, row=4, col=5, goal_row=0, goal_col=9),
]

# (not in SAMPLES, whose indices the tests use): staying never, as for a forced agent
PUSH = pm.Push(agent=3, tick=12, row=4, col=5, off_goal=1, scores=[float("-inf"), 1.5, -0.25, float("-inf"), 2.0],
               priority=-1.625)


@pytest.mark.parametrize("sample", SAMPLES, ids=lambda s: s.NAME)
def test_round_trip_through_the_wire(sample):
    back = type(sample).from_msg(wire(sample.to_msg()))
    assert (back[0] if isinstance(back, list) else back) == sample


def test_cell_pose_round_trip_and_metres():
    msg = pm.CellPose(row=0, col=4, tick=9).to_msg(FRAME)
    # Row 0 is the north (top) row: y = (4 - 0 - 0.5) * 0.5; col 4: x = 4.5 * 0.5.
    assert (msg.pose.position.x, msg.pose.position.y, msg.header.frame_id) == (2.25, 1.75, "map")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (9, 0)
    assert pm.CellPose.from_msg(wire(msg), FRAME) == pm.CellPose(0, 4, 9)


@pytest.mark.parametrize("row,col,tick,res", [(0, 4, 9, 0.5), (3, 0, 0, 1.0), (3, 4, 2**31 - 1, 0.05)])
def test_cell_pose_bytes_are_rclpys_serialization(row, col, tick, res):
    from rclpy.serialization import serialize_message

    frame = pm.GridFrame(4, 5, res)
    pose = pm.CellPose(row=row, col=col, tick=tick)
    assert pose.pose_bytes(frame) == bytes(serialize_message(pose.to_msg(frame)))
    with pytest.raises(pm.RangeError):
        pm.CellPose(row=4, col=0, tick=1).pose_bytes(frame)


def test_observation_wire_layout_is_readable():
    msg = obs().to_msg()
    d = msg.layout.dim
    assert d[0].label == "pico.obs/1 agent=3 episode=1 tick=12 row=4 col=5"
    assert [(x.label, x.size, x.stride) for x in d[1:]] == [("channel", 4, 484), ("row", 11, 121), ("col", 11, 11)]
    assert (d[0].size, d[0].stride, msg.layout.data_offset, len(msg.data)) == (1, 484, 3, 487)
    assert list(msg.data[:3]) == pytest.approx([0.6, -0.8, 5.0])


def test_map_rows_are_flipped_north_up():
    gm = SAMPLES[5]
    msg = gm.to_msg()
    # OccupancyGrid row 0 is the southmost = grid row 3 = [0, 0, 0, 0, 1].
    assert list(msg.data[:5]) == [0, 0, 0, 0, 100]
    assert (msg.info.width, msg.info.height, msg.info.resolution) == (5, 4, 0.5)


def test_command_and_beacon_labels():
    assert SAMPLES[4].to_msg().layout.dim[0].label == "pico.cmd/2 agent=3 tick=12 row=3 col=5"
    assert list(SAMPLES[4].to_msg().data) == []
    assert pm.Command.move(3, 12, (4, 5), 4) == SAMPLES[4] and SAMPLES[4].action_from((4, 5)) == 4
    assert pm.Command.move(3, 12, (0, 0), 4) == pm.Command(3, 12, -1, 0)  # off the map: the bridge refuses it
    with pytest.raises(pm.RangeError):
        SAMPLES[4].action_from((4, 6))
    assert SAMPLES[1].to_msg().layout.dim[0].label == "pico.beacon/2 agent=3 tick=12 row=4 col=5 role=head waiting=6"
    assert SAMPLES[8].to_msg().layout.dim[0].label == "pico.claim/1 agent=3 tick=12 row=4 col=5 action=2"
    assert SAMPLES[8].as_tuple() == (3, 4, 5, 2, -1.625)
    assert PUSH.to_msg().layout.dim[0].label == "pico.push/1 agent=3 tick=12 row=4 col=5 off_goal=1"
    assert PUSH.as_tuple() == (3, 4, 5, (-np.inf, 1.5, -0.25, -np.inf, 2.0), -1.625, 1)


def test_push_round_trips_with_never_moves():
    """-inf (never) travels; the bytes are the serialized message."""
    back = pm.Push.from_msg(wire(PUSH.to_msg()))
    assert back == PUSH and back.as_tuple() == PUSH.as_tuple()
    assert pm.Push.from_msg(deserialize_message(PUSH.to_bytes(), std_msgs.Float32MultiArray)) == PUSH
    with pytest.raises(pm.NonFiniteError, match="NaN or \\+infinity"):
        pm.Push(3, 12, 4, 5, 0, [0.0, np.nan, 0.0, 0.0, 0.0], 0.0)


@settings(max_examples=40, deadline=None)
@given(agent=st.integers(0, 63), head=st.integers(-1, 63), tick=st.integers(0, 2**31 - 1),
       vec=st.lists(st.floats(-1e6, 1e6, width=32), min_size=0, max_size=64))
def test_cluster_message_round_trip_property(agent, head, tick, vec):
    m = pm.ClusterMessage(agent, head, tick, np.array(vec, np.float32))
    assert pm.ClusterMessage.from_msg(wire(m.to_msg())) == m


def test_cluster_message_head_tells_the_role():
    v = np.zeros(4, np.float32)
    assert [pm.ClusterMessage(3, h, 12, v).role for h in (3, 7, -1)] == ["head", "member", "undefined"]
    assert pm.ClusterMessage.from_msg(pm.ClusterMessage(3, -1, 12, v).to_msg(), pm.Expect(n_agents=8)).head == -1


@pytest.mark.parametrize("m", SAMPLES[:5] + SAMPLES[7:], ids=lambda m: m.NAME)
def test_to_bytes_is_the_serialized_message(m):
    msg = m.to_msg()
    assert deserialize_message(m.to_bytes(), type(msg)) == msg
    assert type(m).from_msg(deserialize_message(m.to_bytes(), type(msg))) == m


def test_key_label_is_format_label():
    """The per-class label template (Schema._key_label) writes what envelope.format_label writes."""
    from pico_msgs_py.envelope import format_label

    for m in [s for s in SAMPLES if s.NAME in ("pico.beacon", "pico.cluster", "pico.cmd", "pico.claim", "pico.tick",
                                                "pico.state")]:
        assert m._key_label() == format_label(m.NAME, m.VERSION, {k: getattr(m, k) for k in m.KEYS})
    assert SAMPLES[-1]._key_label() == ("pico.state/1 agent=3 episode=1 tick=12 row=4 col=5 goal_row=0 goal_col=9 "
                                        "busy=0 dest_row=4 dest_col=5")
    assert pm.Beacon(3, 12, 4, 5, "head", 0.5, np.int64(6))._key_label() == "pico.beacon/2 agent=3 tick=12 row=4 col=5 role=head waiting=6"


def test_parse_ints_is_parse_label_then_to_int():
    """envelope.parse_ints (one match for the labels the schemas write) gives what parse_label and
    to_int give, and for any other label the same error."""
    from pico_msgs_py.envelope import parse_ints, parse_label, to_int
    from pico_msgs_py.errors import SchemaError

    keys = ("agent", "head", "tick")

    def slow(label):
        raw = parse_label(label, "pico.cluster", 1, keys)
        return {k: to_int("pico.cluster", k, raw[k]) for k in keys}

    good = ["pico.cluster/1 agent=3 head=-1 tick=12", "pico.cluster/1 tick=12 agent=3 head=3"]
    bad = ["pico.cluster/1 agent=3 head=-1", "pico.cluster/2 agent=3 head=-1 tick=12", "pico.cluster/1 agent=3 head=x tick=1",
           "pico.cluster/1 agent=3 head=1 tick=1 tick=1", "pico.cluster/1 agent=3 head=1 tick=1\n", "pico.cluster/1 agent=٣ head=1 tick=1",
           "pico.cluster/1 agent=1234567890123 head=1 tick=1", "", None]
    assert parse_ints(good[0], "pico.cluster", 1, keys) == {"agent": 3, "head": -1, "tick": 12}
    for label in good:
        assert parse_ints(label, "pico.cluster", 1, keys) == slow(label)
    for label in bad:
        with pytest.raises(SchemaError) as fast:
            parse_ints(label, "pico.cluster", 1, keys)
        with pytest.raises(SchemaError) as ref:
            slow(label)
        assert (type(fast.value), str(fast.value)) == (type(ref.value), str(ref.value))


@pytest.mark.parametrize("m", SAMPLES[:5] + SAMPLES[7:], ids=lambda m: m.NAME)
def test_read_multiarray_equals_rclpy_deserialization(m):
    from pico_msgs_py.cdr import read_multiarray

    msg = m.to_msg()
    got = read_multiarray(m.to_bytes(), "u1" if isinstance(msg, std_msgs.UInt8MultiArray) else "<f4")
    assert [(d.label, d.size, d.stride) for d in got.layout.dim] == \
        [(d.label, d.size, d.stride) for d in msg.layout.dim]
    assert got.layout.data_offset == msg.layout.data_offset
    assert np.array_equal(got.data, np.asarray(msg.data))
    assert type(m).from_msg(got) == m


@settings(max_examples=200, deadline=None)
@given(cut=st.integers(0, 2100), junk=st.binary(max_size=8))
def test_read_multiarray_rejects_damaged_bytes_cleanly(cut, junk):
    from pico_msgs_py.cdr import CDRError, read_multiarray

    raw = obs().to_bytes()
    damaged = raw[:cut] + junk
    if damaged == raw:
        return
    try:
        read_multiarray(damaged)
    except CDRError:
        return  # the only error it may raise
    # it parsed (a well-formed array again): the schema accepts it or rejects it, nothing else
    try:
        pm.Observation.from_msg(read_multiarray(damaged))
    except pm.SchemaError:
        pass


def test_observation_bytes_from_the_sims_arrays():
    o = obs()
    values = np.concatenate([o.goal_vec, o.fov.ravel()])
    assert pm.agent.observation_bytes(3, 1, 12, 4, 5, 11, values) == o.to_bytes()


# --- rejections -----------------------------------------------------------------------------

def relabel(msg, label):
    msg.layout.dim[0].label = label
    return msg


E = pm.Expect(n_agents=8, tick=12, agent=3, shape=(10, 10), dim=32)


CASES = [
    # version mismatch, for each envelope schema
    (pm.Observation, lambda: relabel(obs().to_msg(), "pico.obs/2 agent=3 episode=1 tick=12 row=4 col=5"), pm.ANY, pm.VersionError),
    (pm.Beacon, lambda: relabel(SAMPLES[1].to_msg(), "pico.beacon/0 agent=3 tick=12 row=4 col=5 role=head"), pm.ANY, pm.VersionError),
    (pm.ClusterMessage, lambda: relabel(SAMPLES[2].to_msg(), "pico.cluster/2 agent=3 head=7 tick=12"), pm.ANY, pm.VersionError),
    (pm.Broadcast, lambda: relabel(SAMPLES[3].to_msg(), "pico.broadcast/9 agent=7 tick=12 to=3"), pm.ANY, pm.VersionError),
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), "pico.cmd/1 agent=3 tick=12 row=3 col=5"), pm.ANY, pm.VersionError),
    # not this schema / malformed envelope or layout
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), "pico.beacon/1 agent=3 tick=12 row=3 col=5"), pm.ANY, pm.MalformedError),
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), "pico.cmd/2 agent=3 tick=12 row=3"), pm.ANY, pm.MalformedError),
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), "pico.cmd/2 agent=3 tick=12 row=3 col=5 extra=1"), pm.ANY, pm.MalformedError),
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), "pico.cmd/2 agent=x tick=12 row=3 col=5"), pm.ANY, pm.MalformedError),
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), ""), pm.ANY, pm.MalformedError),
    (pm.Command, lambda: std_msgs.UInt8MultiArray(data=[1]), pm.ANY, pm.MalformedError),
    (pm.Command, lambda: with_data(SAMPLES[4].to_msg(), [1]), pm.ANY, pm.ShapeError),
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), "pico.cmd/2 agent=3 tick=12 row=-2 col=5"), pm.ANY, pm.RangeError),
    (pm.Beacon, lambda: relabel(SAMPLES[1].to_msg(), "pico.beacon/2 agent=3 tick=12 row=4 col=5 role=king waiting=0"), pm.ANY, pm.RangeError),
    (pm.Beacon, lambda: with_data(SAMPLES[1].to_msg(), [float("inf")]), pm.ANY, pm.NonFiniteError),
    (pm.Beacon, lambda: with_data(SAMPLES[1].to_msg(), [float("nan")]), pm.ANY, pm.NonFiniteError),
    (pm.Observation, lambda: with_data(obs().to_msg(), [0.6, -0.8, 5.0] + [0.5] * 484), pm.ANY, pm.RangeError),
    (pm.Observation, lambda: with_data(obs().to_msg(), [0.6, -0.8, float("inf")] + [0.0] * 484), pm.ANY, pm.NonFiniteError),
    (pm.Observation, lambda: with_data(obs().to_msg(), [0.0] * 400), pm.ANY, pm.ShapeError),
    (pm.ClusterMessage, lambda: with_data(SAMPLES[2].to_msg(), [float("nan")] * 32), pm.ANY, pm.NonFiniteError),
    # checks against what the receiver knows
    (pm.Command, lambda: pm.Command(9, 12, 1, 1).to_msg(), E, pm.UnknownAgentError),
    (pm.Command, lambda: pm.Command(2, 12, 1, 1).to_msg(), E, pm.SpoofError),
    (pm.Command, lambda: pm.Command(3, 11, 1, 1).to_msg(), E, pm.StaleTickError),
    (pm.ClusterMessage, lambda: pm.ClusterMessage(3, 8, 12, np.zeros(32)).to_msg(), E, pm.UnknownAgentError),
    (pm.ClusterMessage, lambda: relabel(SAMPLES[2].to_msg(), "pico.cluster/1 agent=3 head=-2 tick=12"), pm.ANY, pm.RangeError),
    (pm.ClusterMessage, lambda: pm.ClusterMessage(3, 7, 12, np.zeros(31)).to_msg(), E, pm.ShapeError),
    (pm.Broadcast, lambda: pm.Broadcast(3, 12, (1, 8), np.zeros(32)).to_msg(), E, pm.UnknownAgentError),
    (pm.Broadcast, lambda: relabel(pm.Broadcast(3, 12, (1,), np.zeros(32)).to_msg(), "pico.broadcast/1 agent=3 tick=12 to=1,1"), pm.ANY, pm.MalformedError),
    (pm.Beacon, lambda: pm.Beacon(3, 12, 10, 0, "member", 0.5).to_msg(), E, pm.RangeError),
    (pm.Observation, lambda: obs(tick=13).to_msg(), E, pm.StaleTickError),
    (pm.Observation, lambda: obs(agent=4).to_msg(), E, pm.SpoofError),
    (pm.GridMap, lambda: with_frame(SAMPLES[5].to_msg(), "odom"), pm.ANY, pm.MalformedError),
    (pm.GridMap, lambda: with_data(SAMPLES[5].to_msg(), [50] + [0] * 19), pm.ANY, pm.RangeError),
    (pm.GridMap, lambda: with_data(SAMPLES[5].to_msg(), [0] * 19), pm.ANY, pm.ShapeError),
    (pm.GridMap, lambda: SAMPLES[5].to_msg(), pm.Expect(shape=(5, 4)), pm.ShapeError),
    (pm.Metrics, lambda: with_schema(SAMPLES[6].to_msg(), "pico.metrics/2"), pm.ANY, pm.VersionError),
    (pm.Metrics, lambda: SAMPLES[6].to_msg(), pm.Expect(tick=41), pm.StaleTickError),
    (pm.Intent, lambda: relabel(SAMPLES[7].to_msg(), "pico.intent/2 agent=3 tick=12"), pm.ANY, pm.VersionError),
    (pm.Intent, lambda: with_data(SAMPLES[7].to_msg(), [0.0] * 6 + [float("nan")]), pm.ANY, pm.NonFiniteError),
    (pm.Intent, lambda: with_data(SAMPLES[7].to_msg(), [0.0] * 6 + [0.5]), pm.ANY, pm.RangeError),
    (pm.Intent, lambda: with_data(SAMPLES[7].to_msg(), [0.0] * 6), pm.ANY, pm.ShapeError),
    (pm.Intent, lambda: pm.Intent(2, 12, np.zeros(5), 0.0, False).to_msg(), E, pm.SpoofError),
    (pm.Intent, lambda: pm.Intent(3, 11, np.zeros(5), 0.0, False).to_msg(), E, pm.StaleTickError),
    (pm.Beacon, lambda: relabel(SAMPLES[1].to_msg(), "pico.beacon/2 agent=3 tick=12 row=4 col=5 role=head waiting=-1"), pm.ANY, pm.RangeError),
    (pm.Beacon, lambda: relabel(SAMPLES[1].to_msg(), "pico.beacon/1 agent=3 tick=12 row=4 col=5 role=head"), pm.ANY, pm.VersionError),
    (pm.Claim, lambda: relabel(SAMPLES[8].to_msg(), "pico.claim/1 agent=3 tick=12 row=4 col=5 action=5"), pm.ANY, pm.RangeError),
    (pm.Claim, lambda: with_data(SAMPLES[8].to_msg(), [float("nan")]), pm.ANY, pm.NonFiniteError),
    (pm.Claim, lambda: with_data(SAMPLES[8].to_msg(), [0.0, 1.0]), pm.ANY, pm.ShapeError),
    (pm.Claim, lambda: pm.Claim(2, 12, 4, 5, 1, 0.0).to_msg(), E, pm.SpoofError),
    (pm.Claim, lambda: pm.Claim(3, 11, 4, 5, 1, 0.0).to_msg(), E, pm.StaleTickError),
    (pm.Claim, lambda: pm.Claim(3, 12, 10, 0, 1, 0.0).to_msg(), E, pm.RangeError),
    (pm.Push, lambda: with_data(PUSH.to_msg(), [0.0, float("nan"), 0.0, 0.0, 0.0, 0.5]), pm.ANY, pm.NonFiniteError),
    (pm.Push, lambda: with_data(PUSH.to_msg(), [float("inf"), 0.0, 0.0, 0.0, 0.0, 0.5]), pm.ANY, pm.NonFiniteError),
    (pm.Push, lambda: with_data(PUSH.to_msg(), [0.0] * 5 + [float("-inf")]), pm.ANY, pm.NonFiniteError),
    (pm.Push, lambda: with_data(PUSH.to_msg(), [0.0] * 5), pm.ANY, pm.ShapeError),
    (pm.Push, lambda: relabel(PUSH.to_msg(), "pico.push/1 agent=3 tick=12 row=4 col=5 off_goal=2"), pm.ANY, pm.RangeError),
    (pm.Push, lambda: relabel(PUSH.to_msg(), "pico.push/2 agent=3 tick=12 row=4 col=5 off_goal=0"), pm.ANY, pm.VersionError),
    (pm.Push, lambda: PUSH.to_msg(), pm.Expect(n_agents=8, agent=2), pm.SpoofError),
    (pm.Push, lambda: PUSH.to_msg(), pm.Expect(tick=11), pm.StaleTickError),
    (pm.Push, lambda: PUSH.to_msg(), pm.Expect(shape=(4, 4)), pm.RangeError),
    # integers every receiver refuses, whatever it knows (issue 14: a cell >= 2**63 killed an agent)
    (pm.Observation, lambda: relabel(obs().to_msg(), f"pico.obs/1 agent=3 episode=1 tick=12 row={2**63} col=5"), pm.ANY, pm.MalformedError),
    (pm.Observation, lambda: relabel(obs().to_msg(), f"pico.obs/1 agent=3 episode=1 tick=12 row={2**31} col=5"), pm.ANY, pm.RangeError),
    (pm.Observation, lambda: relabel(obs().to_msg(), "pico.obs/1 agent=3 episode=1 tick=12 row=-1 col=5"), pm.ANY, pm.RangeError),
    (pm.Observation, lambda: relabel(obs().to_msg(), "pico.obs/1 agent=3 episode=1 tick=1_2 row=4 col=5"), pm.ANY, pm.MalformedError),
    (pm.Observation, lambda: relabel(obs().to_msg(), "pico.obs/1 agent=3 episode=1 tick=\u0661\u0662 row=4 col=5"), pm.ANY, pm.MalformedError),
    (pm.Beacon, lambda: relabel(SAMPLES[1].to_msg(), "pico.beacon/2 agent=4096 tick=12 row=4 col=5 role=head waiting=0"), pm.ANY, pm.RangeError),
    (pm.Command, lambda: relabel(SAMPLES[4].to_msg(), "pico.cmd/2 agent=3 tick=12 row=3 col=5" + " " * 40000), pm.ANY, pm.MalformedError),
    (pm.Broadcast, lambda: relabel(SAMPLES[3].to_msg(), "pico.broadcast/1 agent=7 tick=12 to=" + ",".join(["1"] * 5000)), pm.ANY, pm.RangeError),
    (pm.ClusterMessage, lambda: pm.ClusterMessage(3, 7, 12, np.zeros(32)).to_msg().__class__(
        layout=pm.ClusterMessage(3, 7, 12, np.zeros(4097)).to_msg().layout, data=[0.0] * 4097), pm.ANY, pm.ShapeError),
    (pm.Observation, lambda: pm.Observation(3, 1, 12, 4, 5, np.zeros((4, 11, 11)), [0, 0, 0]).to_msg().__class__(
        layout=big_obs_layout(), data=[0.0] * (3 + 4 * 103 * 103)), pm.ANY, pm.ShapeError),
    (pm.GridMap, lambda: with_size(SAMPLES[5].to_msg(), 9000, 1), pm.ANY, pm.ShapeError),
    (pm.GridMap, lambda: with_size(SAMPLES[5].to_msg(), 4096, 4097), pm.ANY, pm.ShapeError),
]


def big_obs_layout():
    from pico_msgs_py.base import layout
    return layout("pico.obs/1 agent=3 episode=1 tick=12 row=4 col=5", (("channel", 4), ("row", 103), ("col", 103)), 3)


def with_size(msg, h, w):
    msg.info.height, msg.info.width = h, w
    return msg


def with_data(msg, data):
    msg.data = data
    return msg


def with_frame(msg, frame):
    msg.header.frame_id = frame
    return msg


def with_schema(msg, schema):
    msg.status[0].values[0].value = schema
    return msg


@pytest.mark.parametrize("schema,make,expect,error", CASES,
                         ids=[f"{c[0].NAME}-{c[3].__name__}-{i}" for i, c in enumerate(CASES)])
def test_rejections(schema, make, expect, error):
    with pytest.raises(error) as ei:
        schema.from_msg(wire(make()), expect)
    assert isinstance(ei.value, pm.SchemaError) and ei.value.reason in pm.REASONS
    assert schema.NAME in str(ei.value)


@pytest.mark.parametrize("make,error", [
    (lambda: with_frame(pm.CellPose(0, 0, 1).to_msg(FRAME), "odom"), pm.MalformedError),
    (lambda: moved(0.3, 0.0), pm.RangeError),          # off the cell centre
    (lambda: moved(0.0, 1.0), pm.RangeError),          # off the map (row -1)
    (lambda: moved(float("nan"), 0.0), pm.NonFiniteError),
])
def test_cell_pose_rejections(make, error):
    with pytest.raises(error):
        pm.CellPose.from_msg(wire(make()), FRAME)


def moved(dx, dy):
    msg = pm.CellPose(0, 0, 1).to_msg(FRAME)
    msg.pose.position.x += dx
    msg.pose.position.y += dy
    return msg


def test_construction_validates_too():
    with pytest.raises(pm.RangeError):
        pm.Command(0, 0, 5, -2)
    with pytest.raises(pm.ShapeError):
        obs(fov=np.zeros((4, 10, 10)))
    with pytest.raises(pm.NonFiniteError):
        pm.Metrics("pico_sim", 0, 0, {"CR": float("nan")})


def test_topics_table():
    names = [t.name for t in topics.TOPICS]
    assert names == ["/map", "/clock", "/agv_<id>/tick", "/agv_<id>/obs", "/agv_<id>/pose", "/agv_<id>/exec",
                     "/agv_<id>/goal", "/agv_<id>/cmd", "/agv_<id>/intent", "/pico/states", "/pico/beacons", "/pico/cluster",
                     "/pico/broadcast", "/pico/claims", "/pico/pushes", "/pico/reports", "/diagnostics", "/pico/markers"]
    assert topics.TOPIC_BY_NAME["/agv_<id>/cmd"].resolve(7) == topics.cmd_topic(7) == "/agv_7/cmd"
    assert topics.TOPIC_BY_NAME["/agv_<id>/exec"].resolve(7) == topics.exec_topic(7) == "/agv_7/exec"
    assert topics.TOPIC_BY_NAME["/agv_<id>/intent"].resolve(7) == topics.intent_topic(7) == "/agv_7/intent"
    assert [t.only_when for t in topics.TOPICS if t.only_when] == ["publish_obs on", "shield off", "shield on",
                                                                   "coordinate on", "push on", "async on"]
    m = topics.TOPIC_BY_NAME["/map"]
    assert (m.type_name, m.qos.depth, m.qos.durability.name, m.qos.reliability.name) == \
        ("nav_msgs/msg/OccupancyGrid", 1, "TRANSIENT_LOCAL", "RELIABLE")
    assert topics.SENSOR_QOS.reliability.name == "BEST_EFFORT"
    assert topics.SHARED_QOS.depth >= 100


def test_markers():
    arr = scene_markers(FRAME, 3, [[0, 0], [3, 4]], [[1, 1], [0, 4]], roles={1: "head"})
    kinds = [(m.ns, m.type, m.action) for m in arr.markers]
    assert kinds[0][2] == 3  # DELETEALL first
    assert [k[0] for k in kinds[1:]] == ["pico.markers/1 agents", "pico.markers/1 goals", "pico.markers/1 links",
                                         "pico.markers/1 heads", "pico.markers/1 clusters"]
    agents = arr.markers[1]
    assert [(p.x, p.y) for p in agents.points] == [(0.25, 1.75), (2.25, 0.25)]
    assert [(p.x, p.y) for p in arr.markers[4].points] == [(2.25, 0.25)]  # agent 1 is the head
    # Its 11-cell field of view: a square of 4 segments, 5.5 * 0.5 m either side of it.
    assert [(p.x, p.y) for p in arr.markers[5].points[:2]] == [(-0.5, -2.5), (5.0, -2.5)]
    assert len(arr.markers[5].points) == 8
    assert len(scene_markers(FRAME, 3, [[0, 0]], [[1, 1]]).markers) == 4  # no roles: no clusters
    wire(arr)


def test_no_torch_import():
    code = "import sys, pico_msgs_py, pico_msgs_py.topics, pico_msgs_py.markers; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


def test_readme_topic_table_is_the_code_s():
    from pathlib import Path

    readme = (Path(pm.__file__).parent / "README.md").read_text()
    assert topics.topic_table() in readme


def test_read_multiarray_takes_the_wire_padding_of_a_command():
    """Between processes DDS pads the payload with zeros to a multiple of 4 bytes (measured:
    a pico.cmd/1 of 77 bytes arrives as 80); that padding is read, nothing else is."""
    from pico_msgs_py.cdr import CDRError, read_multiarray

    from pico_msgs_py import cdr

    raw = cdr.uint8_multiarray(cdr.layout("x", (("action", 1),)), bytes((4,)))  # (pico.cmd/1's layout)
    assert len(raw) % 4 == 1
    assert list(read_multiarray(raw + b"\0\0\0", "u1").data) == [4]
    for bad in (raw + b"\0", raw + b"\0\0\0\0\0\0\0", raw + b"\0\1\0"):
        with pytest.raises(CDRError):
            read_multiarray(bad, "u1")
