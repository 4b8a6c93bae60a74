"""pico_msgs_py.auth (HMAC-SHA256 seals, the verifier's drop reasons) and pico_msgs_py.counts."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float32MultiArray, UInt8MultiArray

import pico_msgs_py as pm
from pico_msgs_py import auth, cdr
from pico_msgs_py.counts import TopicCounts, receive

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
CMD3 = "/agv_3/cmd"


def sealed_cmd(signer, col=2, tick=12, agent=3, topic=CMD3) -> bytes:
    return signer.seal_bytes(pm.Command(agent, tick, 1, col).to_bytes(), topic, "u1")


def open_cmd(ver, raw, topic=CMD3, senders=("3",)):
    sender, m = ver.open(cdr.read_multiarray(raw, "u1"), topic, senders)
    return sender, pm.Command.from_msg(m)


def test_seal_then_open_gives_the_message_back_exactly():
    s, v = auth.Signer(KEY, "3", start=100), auth.Verifier(KEY)
    raw = sealed_cmd(s)
    label = cdr.read_multiarray(raw, "u1").layout.dim[0].label
    assert label.startswith("pico.cmd/2 agent=3 tick=12 row=1 col=2 from=3 seq=100 mac=") and len(label.split("mac=")[1]) == 64
    assert open_cmd(v, raw) == ("3", pm.Command(3, 12, 1, 2))
    # the same bytes deserialize as an ordinary UInt8MultiArray, and open the same way
    msg = deserialize_message(raw, UInt8MultiArray)
    sender, m = auth.Verifier(KEY).open(msg, CMD3, {"3"})  # a fresh verifier: seq 100 is new to it
    assert (sender, pm.Command.from_msg(m)) == ("3", pm.Command(3, 12, 1, 2))


def test_seal_msg_equals_seal_bytes():
    a, b = auth.Signer(KEY, "sim", start=7), auth.Signer(KEY, "sim", start=7)
    o = pm.Observation(3, 0, 5, 1, 2, np.zeros((4, 3, 3)), [0.6, 0.8, 2.0])
    via_msg = serialize_message(a.seal_msg(o.to_msg(), "/agv_3/obs"))
    assert via_msg == b.seal_bytes(o.to_bytes(), "/agv_3/obs")
    _, m = auth.Verifier(KEY).open(cdr.read_multiarray(via_msg), "/agv_3/obs", {"sim"})
    assert pm.Observation.from_msg(m) == o


def test_seal_wire_is_seal_bytes_of_to_bytes_for_every_agent_message():
    """Signer.seal_schema (from the message's parts, no serialize-then-reread) gives the very bytes
    seal_bytes(to_bytes()) gives; the command's MAC is the documented HMAC of its canonical form."""
    import hashlib
    import hmac

    msgs = [pm.Command(3, 12, 1, 2), pm.TickPose(3, 0, 12, 1, 2, 1, 1, 3), pm.State(3, 0, 12, 1, 2, 7, 8),
            pm.Beacon(3, 12, 1, 2, "head", -0.125, 4), pm.ClusterMessage(3, 3, 12, np.arange(4) / 8),
            pm.Broadcast(3, 12, (0, 3, 9), np.arange(4) / 8), pm.Intent(3, 12, np.arange(5) / 4, 0.5, True),
            pm.Claim(3, 12, 1, 2, 4, 0.25), pm.Push(3, 12, 1, 2, 1, [-np.inf, 0.5, -1.25, -np.inf, 2.0], 0.25)]
    a, b = auth.Signer(KEY, "3", start=100), auth.Signer(KEY, "3", start=100)
    for m in msgs:
        for _ in range(2):  # (seq 100, then 101)
            assert a.seal_schema(m, CMD3) == b.seal_bytes(m.to_bytes(), CMD3, m.DTYPE), m
    raw = auth.Signer(KEY, "3", start=100).seal_schema(pm.Command(3, 12, 1, 2), CMD3)
    body = "pico.cmd/2 agent=3 tick=12 row=1 col=2 from=3 seq=100"
    mac = hmac.new(KEY, b"\0".join([b"pico.auth/1", CMD3.encode(), body.encode(), b"none:0:0", b"0", b""]),
                   hashlib.sha256).hexdigest()
    assert cdr.read_multiarray(raw, "u1").layout.dim[0].label == f"{body} mac={mac}"
    assert open_cmd(auth.Verifier(KEY), raw) == ("3", pm.Command(3, 12, 1, 2))


def retagged(raw, change):
    msg = deserialize_message(raw, UInt8MultiArray)
    msg.layout.dim[0].label = change(msg.layout.dim[0].label)
    return serialize_message(msg)


@pytest.mark.parametrize("make,reason", [
    (lambda s: pm.Command(3, 12, 1, 2).to_bytes(), "no_tag"),                                  # unsealed
    (lambda s: auth.Signer(KEY, "5").seal_bytes(pm.Command(3, 12, 1, 2).to_bytes(), CMD3, "u1"), "foreign_sender"),
    (lambda s: auth.Signer(KEY, "sim").seal_bytes(pm.Command(3, 12, 1, 2).to_bytes(), CMD3, "u1"), "foreign_sender"),
    (lambda s: auth.Signer(OTHER, "3").seal_bytes(pm.Command(3, 12, 1, 2).to_bytes(), CMD3, "u1"), "bad_tag"),
    (lambda s: sealed_cmd(s, topic="/agv_5/cmd"), "bad_tag"),                                # another topic's
    (lambda s: sealed_cmd(s).replace(b"col=2", b"col=3"), "bad_tag"),                       # target changed
    (lambda s: sealed_cmd(s).replace(b"tick=12", b"tick=13"), "bad_tag"),                   # header changed
    (lambda s: retagged(sealed_cmd(s), lambda lab: lab[:-1]), "no_tag"),                    # 63 hex digits
    (lambda s: retagged(sealed_cmd(s), lambda lab: lab.replace(" seq=", " seq=x")), "no_tag"),
    (lambda s: retagged(sealed_cmd(s), lambda lab: lab[:-1] + "0" if lab[-1] != "0" else lab[:-1] + "1"), "bad_tag"),
])
def test_verifier_drops_by_reason(make, reason):
    s, v = auth.Signer(KEY, "3"), auth.Verifier(KEY)
    raw = make(s)
    with pytest.raises(auth.AuthError) as e:
        open_cmd(v, raw)
    assert e.value.reason == reason and reason in pm.REASONS


def test_replays_are_dropped_in_and_out_of_order():
    s, v = auth.Signer(KEY, "3", start=0), auth.Verifier(KEY)
    msgs = [sealed_cmd(s, tick=t) for t in range(100)]
    for k in (5, 3, 4, 0):
        open_cmd(v, msgs[k])  # out of order within the window: accepted once each
    for k in (5, 3, 4, 0):
        with pytest.raises(auth.AuthError, match="already seen"):
            open_cmd(v, msgs[k])
    open_cmd(v, msgs[90])
    with pytest.raises(auth.AuthError) as e:
        open_cmd(v, msgs[20])  # 70 behind the newest: outside the window
    assert e.value.reason == "replay"
    open_cmd(v, msgs[27])  # 63 behind: inside, never seen
    # windows are per sender and topic: agent 4's seq 5 is not agent 3's
    s4 = auth.Signer(KEY, "4", start=5)
    raw = s4.seal_bytes(pm.Command(4, 1, 1, 0).to_bytes(), "/agv_4/cmd", "u1")
    assert open_cmd(v, raw, "/agv_4/cmd", {"4"})[0] == "4"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 200), min_size=1, max_size=60))
def test_each_sequence_number_is_accepted_at_most_once(seqs):
    v, seen, top = auth.Verifier(KEY), set(), -1
    for q in seqs:
        try:
            v._check_seq("3", CMD3, q)
            ok = True
        except auth.AuthError:
            ok = False
        assert ok == (q not in seen and q > top - auth.REPLAY_WINDOW)
        if ok:
            seen.add(q)
            top = max(top, q)


def test_without_a_key_everything_passes_and_the_trailer_is_removed():
    v = auth.Verifier(None)
    raw = sealed_cmd(auth.Signer(KEY, "3"))
    assert open_cmd(v, raw) == ("3", pm.Command(3, 12, 1, 2))
    assert open_cmd(v, pm.Command(3, 12, 1, 2).to_bytes()) == (None, pm.Command(3, 12, 1, 2))


def test_key_files(tmp_path):
    p = auth.new_key_file(tmp_path / "k" / "fleet.key")
    assert p.stat().st_mode & 0o777 == 0o600 and len(auth.load_key(p)) == 32
    assert auth.key_from("", {"PICO_FLEET_KEY_FILE": str(p)}) == auth.load_key(p)
    assert auth.key_from("", {}) is None
    for text in ("", "abc", "zz" * 20, "0" * 31):
        (tmp_path / "bad").write_text(text)
        with pytest.raises(auth.FleetKeyError, match="hex digits"):
            auth.load_key(tmp_path / "bad")
    with pytest.raises(auth.FleetKeyError, match="No such file"):
        auth.load_key(tmp_path / "missing")


def test_counts_add_up_and_receive_never_raises():
    c, lines = TopicCounts(), []

    def handle(m):
        if m == "dup":
            return "duplicate"
        if m == "boom":
            raise KeyError("x")
        if m == "bad":
            return pm.Command.from_msg(UInt8MultiArray(data=[1]))
        return None

    for m in ["ok", "dup", "boom", "bad", "ok", b"\x00"]:
        receive(c, CMD3, lambda x: cdr.read_multiarray(x) if isinstance(x, bytes) else handle(x), m, lines.append)
    c.add_sent("/agv_3/obs", 4)
    assert c.as_dict() == {"received": {CMD3: {"accepted": 2, "own": 0, "dropped": {
        "duplicate": 1, "error": 1, "malformed": 2}}}, "sent": {"/agv_3/obs": 4}}
    assert c.total(CMD3) == 6 and sum(c.dropped().values()) == 4 and len(lines) == 1
    assert TopicCounts.from_dict(c.as_dict()).as_dict() == c.as_dict()
    assert c.metric_values()["rx:/agv_3/cmd:malformed"] == 2 and c.metric_values()["tx:/agv_3/obs"] == 4
    pm.Metrics("x", 0, 0, c.metric_values())  # valid /diagnostics values
