"""A hostile participant in a run's ROS domain: the fuzz test (tests/test_fuzz.py) and
`pico bench fuzz` run it beside a real `pico run`.

It listens to the run (raw subscriptions: it keeps the latest message of each topic) and, once
tick 0 has begun, sends on every topic the sim or the agents subscribe to messages that no
receiver may use, each counted under the drop reason every receiver must give it (`expected`):

  /agv_<i>/tick, /agv_<i>/cmd (or /intent), /pico/states, /pico/beacons, /pico/cluster,
  /pico/broadcast, /pico/claims, /pico/pushes: bytes that are no MultiArray and truncated messages (malformed), and the latest
  real message with its content made stale (tick - 1000), future (tick + 1000), out of range
  (a cell or tick of 2**40), non-finite (NaN values, action 200), from an unknown agent (n + 3),
  spoofed (another agent's id) or unchanged, each sent unsealed (no_tag), sealed with another
  key (bad_tag) or sealed as a sender that may not publish there (foreign_sender); and the real
  messages replayed as they were (replay).
  /map: a map of another size (shape), a cell value that is neither free nor obstacle (range),
  another frame (malformed), a map of the previous episode (stale) and far in the future
  (future), and bytes that are no OccupancyGrid (malformed).
  /agv_<i>/goal: off a cell centre or off the map (range), NaN (nonfinite), another frame
  (malformed), far in the future (future), bytes that are no PoseStamped (malformed).

What it does not send: a well-formed map or goal of the current episode (those standard types
carry no seal, see README "Authentication"). A message is sent only while every receiver of its
topic is matched, paced (PACE_S) and limited per tick of the sim (PER_TICK) below what the
receivers' queues hold (a reader keeps the last 10 of a per-agent topic, 128 of a shared one, 8 of
a latched one): a process that stalls holds up the next tick and so the rogue, before its queue
overflows and loses the oldest messages. So a test can compare counts: for every receiver and
topic, received = the senders' sent + the rogue's (pico_ros.fuzz.counts_agree).
It stops once the sim reports its last episode done, or after `budget` messages.
"""
from __future__ import annotations

import secrets
import time
from collections import Counter

import numpy as np

from pico_msgs_py import auth, cdr
from pico_msgs_py import topics as t

CONTENT = ("copy", "stale", "future", "range", "nonfinite", "unknown", "spoof")
SEALS = {"unsealed": "no_tag", "other_key": "bad_tag", "foreign": "foreign_sender"}
MAP_ATTACKS = {"map_size": "shape", "map_value": "range", "map_frame": "malformed", "map_stale": "stale",
               "map_future": "future", "map_garbage": "malformed"}
GOAL_ATTACKS = {"goal_offcentre": "range", "goal_offmap": "range", "goal_nan": "nonfinite", "goal_frame": "malformed",
                "goal_future": "future", "goal_garbage": "malformed"}
SETTLE_S = 1.0  # a topic's receivers are matched this long before the first message
# seconds between two messages on one topic, by its kind (x `slow`)
# (latched: fast enough that every map and goal attack goes out even when a quiet machine runs the
# whole fuzz run in a few seconds; a CI run at 0.4 s sent only 4 of the 6 map attacks)
PACE_S = {"shared": 0.01, "agent": 0.1, "latched": 0.1}
# messages on one topic between two of the sim's ticks, by its kind: a tick needs every process's
# answer, so a stalled receiver stops the ticks and with them the rogue, long before its queue
# overflows (a CI run on a loaded machine lost messages when only PACE_S bounded the rate)
PER_TICK = {"shared": 12, "agent": 2, "latched": 1}
GARBAGE = b"\x00\x01\x00\x00\xff\xff\xff\xff" + bytes(range(40))  # 2**32-1 dims: no MultiArray


class Rogue:
    """`step()` from the owner's spin loop sends what is due. `sent[topic][reason]` counts what
    every receiver of `topic` must drop under `reason`; `kinds` counts by attack."""

    def __init__(self, node, n_agents: int, procs: int, episodes: int = 1, intents: bool = False,
                 claims: bool = False, markers: bool = True, seed: int = 0, budget: int = 3000,
                 slow: float = 1.0, pushes: bool = False):
        """intents: the agents send intents, not commands (the shield); claims: they exchange claims
        (local coordination); pushes: push claims too (Settings.push); markers: the sim reads the
        cluster messages (its role_markers)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import OccupancyGrid
        from std_msgs.msg import Float32MultiArray, UInt8MultiArray

        self.node, self.n, self.episodes = node, n_agents, episodes
        self.rng = np.random.default_rng(seed)
        self.key = secrets.token_bytes(32)  # not the fleet's
        self.budget, self.slow = budget, slow
        self.cmd_type = Float32MultiArray if intents else UInt8MultiArray
        self.cmd_topic = t.intent_topic if intents else t.cmd_topic
        # topic -> (type, qos, dtype, receivers other than this node)
        self.topics: dict[str, tuple] = {}
        for i in range(n_agents):
            self.topics[t.tick_topic(i)] = (Float32MultiArray, t.OBS_QOS, "<f4", 1)
            self.topics[self.cmd_topic(i)] = (self.cmd_type, t.COMMAND_QOS, "<f4" if intents else "u1", 1)
        self.topics[t.STATES] = (Float32MultiArray, t.SHARED_QOS, "<f4", procs)
        self.topics[t.BEACONS] = (Float32MultiArray, t.SHARED_QOS, "<f4", procs)
        self.topics[t.CLUSTER] = (Float32MultiArray, t.SHARED_QOS, "<f4", procs + int(markers))
        self.topics[t.BROADCAST] = (Float32MultiArray, t.SHARED_QOS, "<f4", procs)
        if claims:
            self.topics[t.CLAIMS] = (Float32MultiArray, t.SHARED_QOS, "<f4", procs)
        if pushes:
            self.topics[t.PUSHES] = (Float32MultiArray, t.SHARED_QOS, "<f4", procs)
        self.latest: dict[str, bytes] = {}
        self.replayable: dict[str, list] = {k: [] for k in self.topics}
        self.mine: set[bytes] = set()
        # The per-agent topics only once the agents talk: the sim counts a subscriber of
        # /agv_<i>/tick as agent i's connection, so an early one of ours let it start an episode
        # before agent i had matched (a CI run lost tick 0 for one agent process that way).
        self.per_agent_heard = False
        for name in self.topics:
            if not name.startswith("/agv_"):
                self._listen(name)
        self.map_msg = None
        node.create_subscription(OccupancyGrid, t.MAP, self._on_map, t.LATCHED_QOS, raw=True)
        node.create_subscription(DiagnosticArray, t.DIAGNOSTICS, self._on_diag, t.DIAGNOSTICS_QOS)
        self.tick = -1
        self.done_episodes = 0
        self.pubs: dict = {}
        self.last_sent: dict[str, float] = {}
        self.sent: dict[str, Counter] = {}
        self.kinds: Counter = Counter()
        self.held = 0  # sends put off until the next tick (PER_TICK)
        self.turn: dict[str, int] = {}
        self.matched_since: dict[str, float] = {}
        self.procs = procs
        self.clock_topic = t.tick_topic(0)  # each of the sim's ticks, once
        # what went out after the last tick heard: at the run's end still in flight while the
        # receivers write their counts and stop, so they may or may not have counted it
        self.since_last_tick: dict[str, Counter] = {}

    # --- listening -----------------------------------------------------------------------------

    def _listen(self, name: str) -> None:
        typ, qos = self.topics[name][:2]
        self.node.create_subscription(typ, name, lambda raw, k=name: self._heard(k, raw), qos, raw=True)

    def _heard(self, topic: str, raw: bytes) -> None:
        if raw in self.mine:
            return
        if not self.per_agent_heard and topic == t.STATES:  # the agents are ticking: the sim has started
            self.per_agent_heard = True
            for name in self.topics:
                if name.startswith("/agv_"):
                    self._listen(name)
        self.latest[topic] = raw
        if topic == self.clock_topic:  # a new tick: every topic's PER_TICK budget starts again
            self.since_last_tick = {}
        box = self.replayable[topic]
        box.append(raw)
        del box[:-8]
        if topic.endswith("/tick"):
            try:
                label = cdr.read_multiarray(raw).layout.dim[0].label
                self.tick = max(self.tick, int(label.split(" tick=")[1].split(" ")[0]))
            except (cdr.CDRError, IndexError, ValueError):
                pass

    def _on_map(self, raw: bytes) -> None:
        from nav_msgs.msg import OccupancyGrid
        from rclpy.serialization import deserialize_message

        if raw not in self.mine:  # (our own forgeries come back too)
            self.map_msg = deserialize_message(raw, OccupancyGrid)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == f"pico: {t.SIM_NODE}" and any(kv.key == "done" for kv in st.values):
                self.done_episodes += 1

    @property
    def finished(self) -> bool:
        return self.done_episodes >= self.episodes or self.total >= self.budget

    @property
    def total(self) -> int:
        return sum(sum(c.values()) for c in self.sent.values())

    # --- sending -------------------------------------------------------------------------------

    def step(self) -> None:
        if self.tick < 0 or self.finished:
            return
        if not self.pubs:  # only now: earlier, our endpoints would count as agents to the sim and the hosts
            from geometry_msgs.msg import PoseStamped
            from nav_msgs.msg import OccupancyGrid

            for name, (typ, qos, _, _) in self.topics.items():
                self.pubs[name] = self.node.create_publisher(typ, name, qos)
            self.pubs[t.MAP] = self.node.create_publisher(OccupancyGrid, t.MAP, t.LATCHED_QOS)
            for i in range(self.n):
                self.pubs[t.goal_topic(i)] = self.node.create_publisher(PoseStamped, t.goal_topic(i), t.LATCHED_QOS)
            return
        now = time.monotonic()
        names = list(self.pubs)
        for k in self.rng.permutation(len(names)):
            name = names[k]
            if now - self.last_sent.get(name, 0.0) < self._pace(name) or not self._matched(name):
                continue
            if not self._tick_budget(name):
                self.held += 1
                continue
            made = self._attack(name)
            if made is None:
                continue
            kind, reason, msg = made
            self.pubs[name].publish(msg)
            if isinstance(msg, bytes):
                self.mine.add(msg)
            self.sent.setdefault(name, Counter())[reason] += 1
            self.since_last_tick.setdefault(name, Counter())[reason] += 1
            self.kinds[kind] += 1
            self.last_sent[name] = now
            if self.finished:
                return

    def _tick_budget(self, name: str) -> bool:
        """Whether `name` may get one more message before the sim's next tick."""
        return sum(self.since_last_tick.get(name, {}).values()) < PER_TICK[self._kind(name)]

    def _kind(self, name: str) -> str:
        return ("latched" if name == t.MAP or name.endswith("/goal") else
                "agent" if name.startswith("/agv_") else "shared")

    def _pace(self, name: str) -> float:
        return PACE_S[self._kind(name)] * self.slow

    def _matched(self, name: str) -> bool:
        """Every receiver matched for SETTLE_S: our writer sees a reader before that reader has
        matched our writer, and what is sent in between never reaches it (measured: the first
        message on a topic was lost for some readers)."""
        if name in self.topics:
            want = self.topics[name][3] + 1  # + our own subscription
        elif name == t.MAP:
            want = self.procs + 1
        else:
            want = 1  # a goal: its agent
        if self.pubs[name].get_subscription_count() < want:
            self.matched_since.pop(name, None)
            return False
        since = self.matched_since.setdefault(name, time.monotonic())
        return time.monotonic() - since >= SETTLE_S

    def _attack(self, name: str):
        if name == t.MAP:
            return self._map_attack()
        if name.endswith("/goal"):
            return self._goal_attack(name)
        raw = self.latest.get(name)
        r = self.rng.random()
        if r < 0.08 or raw is None:  # (nothing heard on it yet, e.g. no head broadcast: garbage only)
            return "garbage", "malformed", GARBAGE[: 8 + int(self.rng.integers(0, 40))]
        dtype = self.topics[name][2]
        if r < 0.16:
            return "truncated", "malformed", raw[: max(0, len(raw) - 4 - int(self.rng.integers(0, 16)))]
        if r < 0.30:
            return "replay", "replay", self.replayable[name][int(self.rng.integers(len(self.replayable[name])))]
        content = CONTENT[int(self.rng.integers(len(CONTENT)))]
        seal = list(SEALS)[int(self.rng.integers(len(SEALS)))]
        return f"{content}/{seal}", SEALS[seal], self._forge(name, raw, dtype, content, seal)

    def _forge(self, name: str, raw: bytes, dtype: str, content: str, seal: str) -> bytes:
        m = cdr.read_multiarray(raw, dtype)
        label = m.layout.dim[0].label
        parts = auth.split_trailer(label)
        env, sender = (parts[0], parts[1]) if parts else (label, None)
        head, *tokens = env.split(" ")
        fields = dict(tok.split("=", 1) for tok in tokens)
        data = np.array(m.data)
        if content == "stale":
            fields["tick"] = str(max(0, int(fields["tick"]) - 1000))
        elif content == "future":
            fields["tick"] = str(int(fields["tick"]) + 1000)
        elif content == "range":
            fields["row" if "row" in fields else "tick"] = str(2**40)
        elif content == "nonfinite":
            data = np.full_like(data, 200) if dtype == "u1" else np.full_like(data, np.nan)
        elif content == "unknown":
            fields["agent"] = str(self.n + 3)
        elif content == "spoof":
            fields["agent"] = str((int(fields["agent"]) + 1) % self.n)
        body = " ".join([head] + [f"{k}={v}" for k, v in fields.items()])
        lay = cdr.layout(body, tuple((d.label, d.size) for d in m.layout.dim[1:]), m.layout.data_offset)
        out = (cdr.uint8_multiarray if dtype == "u1" else cdr.float32_multiarray)(lay, data.astype(dtype).tobytes())
        if seal == "unsealed":
            return out
        who = sender or fields.get("agent", "0")
        if seal == "foreign":  # a sender that may not publish here: the sim on agent topics, an agent on ticks
            who = "0" if name.endswith("/tick") else ("sim" if name.startswith("/agv_") else "9999")
        return auth.Signer(self.key, who).seal_bytes(out, name, dtype)

    def _next(self, name: str, kinds: list) -> str:
        """The attacks of a rarely sent topic in turn, so that each goes out."""
        k = self.turn[name] = self.turn.get(name, -1) + 1
        return kinds[k % len(kinds)]

    def _map_attack(self):
        from rclpy.serialization import serialize_message

        m = self.map_msg
        if m is None or self.tick < m.header.stamp.sec + 2:
            return None  # the agents have had the real map for a while
        kind = self._next(t.MAP, list(MAP_ATTACKS))
        if kind == "map_stale" and m.header.stamp.sec < 1:
            kind = "map_size"
        if kind == "map_garbage":
            return kind, MAP_ATTACKS[kind], GARBAGE
        msg = _copy(m)
        if kind == "map_size":
            msg.info.height = msg.info.width = 5
            msg.data = [0] * 25
        elif kind == "map_value":
            data = list(msg.data)
            data[int(self.rng.integers(len(data)))] = 50
            msg.data = data
        elif kind == "map_frame":
            msg.header.frame_id = "odom"
        elif kind == "map_stale":
            msg.header.stamp.sec = m.header.stamp.sec - 1
            msg.data = [0] * len(msg.data)
        elif kind == "map_future":
            msg.header.stamp.sec = self.tick + 1000
        return kind, MAP_ATTACKS[kind], serialize_message(msg)

    def _goal_attack(self, name: str):
        from geometry_msgs.msg import PoseStamped
        from rclpy.serialization import serialize_message

        m = self.map_msg
        if m is None or self.tick < m.header.stamp.sec + 2:
            return None
        kind = self._next(name, list(GOAL_ATTACKS))
        if kind == "goal_garbage":
            return kind, GOAL_ATTACKS[kind], GARBAGE
        res, h = m.info.resolution, m.info.height
        msg = PoseStamped()
        msg.header.frame_id, msg.header.stamp.sec = "map", m.header.stamp.sec
        msg.pose.position.x, msg.pose.position.y = 0.5 * res, (h - 0.5) * res  # cell (0, 0)'s centre
        if kind == "goal_offcentre":
            msg.pose.position.x += 0.3 * res
        elif kind == "goal_offmap":
            msg.pose.position.x = -0.5 * res
        elif kind == "goal_nan":
            msg.pose.position.y = float("nan")
        elif kind == "goal_frame":
            msg.header.frame_id = "odom"
        elif kind == "goal_future":
            msg.header.stamp.sec = self.tick + 1000
        return kind, GOAL_ATTACKS[kind], serialize_message(msg)

    def report(self) -> dict:
        return {"sent": {k: dict(sorted(v.items())) for k, v in sorted(self.sent.items())},
                "kinds": dict(sorted(self.kinds.items())), "total": self.total, "held": self.held,
                "after_last_tick": {k: dict(sorted(v.items())) for k, v in sorted(self.since_last_tick.items())}}


def _copy(msg):
    from rclpy.serialization import deserialize_message, serialize_message

    return deserialize_message(serialize_message(msg), type(msg))
