"""`pico run --bag`: a rosbag2 MCAP bag of every topic of a real run, and `pico replay --bag`."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from models.config import NetConfig
from models.export import export
from models.network import PicoNet
from pico_msgs_py import topics
from sim.instance import Instance
from sim.movingai import save_instance

ROOT = Path(__file__).resolve().parents[1]
N, EPISODES = 3, 2


def test_run_topics_follow_the_mode():
    names = [n for n, _ in topics.run_topics(2, shield=False, coordinate=False)]
    assert names == ["/map", "/clock", "/agv_0/tick", "/agv_1/tick", "/agv_0/pose", "/agv_1/pose", "/agv_0/exec",
                     "/agv_1/exec", "/agv_0/goal", "/agv_1/goal", "/agv_0/cmd", "/agv_1/cmd", "/pico/states", "/pico/beacons", "/pico/cluster",
                     "/pico/broadcast", "/diagnostics", "/pico/markers"]
    assert {n for n, _ in topics.run_topics(2, shield=False, coordinate=False, publish_obs=True)} - set(names) == \
        {"/agv_0/obs", "/agv_1/obs"}
    shielded = {n for n, _ in topics.run_topics(2, shield=True, coordinate=False)}
    assert shielded - set(names) == {"/agv_0/intent", "/agv_1/intent"} and "/agv_0/cmd" not in shielded
    assert {n for n, _ in topics.run_topics(2, shield=False, coordinate=True)} - set(names) == {"/pico/claims"}


def test_recorder_qos_matches_every_publisher():
    """REP-2003 for a recorder: reliable / transient_local only if all publishers offer it."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from pico_ros.recorder import reader_qos

    q = reader_qos([topics.LATCHED_QOS])
    assert (q.reliability, q.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    q = reader_qos([topics.LATCHED_QOS, topics.COMMAND_QOS])
    assert (q.reliability, q.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
    q = reader_qos([topics.SENSOR_QOS, topics.LATCHED_QOS])
    assert (q.reliability, q.durability) == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)


def test_qos_in_the_metadata_is_the_offered_one():
    from rosbags.rosbag2.metadata import dump_qos_v9

    from pico_ros.bag import _qos

    (d,) = dump_qos_v9([_qos(topics.LATCHED_QOS)])
    assert {k: d[k] for k in ("history", "depth", "reliability", "durability")} == {
        "history": "keep_last", "depth": 1, "reliability": "reliable", "durability": "transient_local"}
    assert d["deadline"] == {"sec": 0, "nsec": 0}  # rclpy's default: no deadline


def test_replay_of_a_folder_that_is_no_bag_is_one_line(tmp_path, capsys):
    from pico_ros.cli import main

    assert main(["replay", "--bag", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"pico replay: {tmp_path}") and "\n" not in err


def test_run_refuses_a_bag_folder_that_exists(tmp_path, capsys):
    from pico_ros.cli import main

    assert main(["run", "--bag", str(tmp_path), "--quiet"]) == 2  # bad input: one line, exit 2
    assert capsys.readouterr().err == f"pico run: --bag {tmp_path} exists; give a new folder\n"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, ros_environ):
    """One real `pico run --bag` (3 agents, 2 episodes, the fleet preset) and its results JSON."""
    tmp = tmp_path_factory.mktemp("bag")
    torch.manual_seed(7)
    model = tmp / "tiny.pt"
    export(PicoNet(NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)).eval(), model, {})
    g = np.zeros((6, 6), bool)
    g[2, 2] = g[3, 4] = True
    inst = Instance(g, np.array([[0, 0], [5, 5], [0, 5]]), np.array([[5, 0], [0, 5], [4, 1]]), name="bag6")
    map_path, _ = save_instance(inst, tmp, "bag6")
    bag, out = tmp / "run_bag", tmp / "run.json"
    cmd = [sys.executable, "-m", "pico_ros.cli", "run", "--map", str(map_path), "--episodes", str(EPISODES),
           "--max-steps", "12", "--model", str(model), "--preset", "fleet", "--bag", str(bag), "--json", str(out),
           "--gif", "",
           "--cmd-deadline", "10", "--timeout", "240", "--logs", str(tmp / "logs")]
    p = subprocess.run(cmd, env=dict(ros_environ), capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    return {"bag": bag, "res": json.loads(out.read_text()), "stdout": p.stdout}


def _sim_status_count(msgs) -> int:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    return sum(any(s.name == "pico: pico_sim" for s in deserialize_message(m, DiagnosticArray).status) for m in msgs)


def test_bag_metadata_lists_every_topic_of_the_run_with_its_count(recorded):
    bag, res = recorded["bag"], recorded["res"]
    records = res["cells"][0]["records"]
    ticks = [r["ros"]["last_tick"] - r["ros"]["first_tick"] for r in records]  # steps; states shown: +1
    assert len(records) == EPISODES and sum(r["ros"]["missing_commands"] for r in records) == 0
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["run_bag.mcap"] and (bag / "run_bag.mcap").is_file()
    listed = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    run = dict(topics.run_topics(N, shield=False, coordinate=True))  # fleet: local coordination on, shield off
    assert set(run) <= set(listed) and set(listed) - set(run) <= {"/rosout", "/parameter_events"}
    for name, spec in run.items():
        assert listed[name]["topic_metadata"]["type"] == spec.type_name
        assert listed[name]["topic_metadata"]["serialization_format"] == "cdr"
    count = {n: t["message_count"] for n, t in listed.items()}
    want = {"/map": EPISODES, "/clock": sum(ticks) + EPISODES, "/pico/markers": sum(ticks) + EPISODES}
    for i in range(N):
        want |= {f"/agv_{i}/goal": EPISODES, f"/agv_{i}/pose": sum(ticks) + EPISODES,
                 f"/agv_{i}/tick": sum(ticks), f"/agv_{i}/cmd": sum(ticks)}
    assert {n: count[n] for n in want} == want
    assert min(count[n] for n in ("/pico/states", "/pico/beacons", "/pico/cluster", "/pico/claims")) >= N * sum(ticks)
    assert meta["message_count"] == sum(count.values())
    (offered,) = listed["/map"]["topic_metadata"]["offered_qos_profiles"]  # the sim's latched map
    assert (offered["reliability"], offered["durability"]) == ("reliable", "transient_local")
    beacon_writers = listed["/pico/beacons"]["topic_metadata"]["offered_qos_profiles"]
    assert len(beacon_writers) == N and {q["reliability"] for q in beacon_writers} == {"reliable"}
    assert meta["custom_data"]["pico.preset"] == "fleet"


def test_the_mcap_reader_parses_the_bag_back(recorded):
    from mcap.reader import make_reader

    bag = recorded["bag"]
    listed = {t["topic_metadata"]["name"]: t["message_count"]
              for t in yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
              ["topics_with_message_count"]}
    counts, diags = {}, []
    with open(bag / "run_bag.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        for schema, channel, message in reader.iter_messages():
            assert (schema.encoding, channel.message_encoding) == ("ros2msg", "cdr")
            assert "offered_qos_profiles" in channel.metadata
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == topics.DIAGNOSTICS:
                diags.append(message.data)
            if channel.topic == topics.MAP:
                assert schema.name == "nav_msgs/msg/OccupancyGrid"
                assert schema.data.decode().startswith("std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n")
    # (a topic the recorder subscribed to that carried nothing, e.g. /parameter_events, is listed
    # with count 0 and has no message in the file)
    assert counts == {topic: n for topic, n in listed.items() if n}
    ticks = sum(r["ros"]["last_tick"] - r["ros"]["first_tick"] for r in recorded["res"]["cells"][0]["records"])
    assert _sim_status_count(diags) == ticks + EPISODES  # one per step, one final per episode


def test_replay_prints_the_runs_table_from_the_bag(recorded):
    from pico_ros.bag import run_results
    from sim.evaluate import format_table
    from sim.metrics import FIELDS, SAFETY_FIELDS

    res = recorded["res"]
    got = run_results(recorded["bag"])
    cell = res["cells"][0]
    assert got["cells"][0] == {k: cell[k] for k in ("size", "agents", "density", "episodes", *FIELDS, *SAFETY_FIELDS)}
    p = subprocess.run([sys.executable, "-m", "pico_ros.cli", "replay", "--bag", str(recorded["bag"])],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == format_table([res]).strip()
    assert format_table([res]).strip() in recorded["stdout"]  # the table pico run printed


def test_the_rviz_config_is_the_generated_one_and_shows_the_runs_topics():
    """params/pico.rviz is written by pico_ros/rviz.py from the topic table: regenerate it with
    `python -m pico_ros.rviz > params/pico.rviz` when this fails."""
    from pico_ros.rviz import AGENTS, rviz_text

    text = (ROOT / "params" / "pico.rviz").read_text()
    assert text == rviz_text()
    cfg = yaml.safe_load(text)["Visualization Manager"]
    assert cfg["Global Options"]["Fixed Frame"] == "map"

    def walk(ds):
        for d in ds:
            yield d
            yield from walk(d.get("Displays", []))

    shown = {d["Topic"]["Value"]: d["Topic"] for d in walk(cfg["Displays"]) if "Topic" in d}
    assert set(shown) == {"/map", "/pico/markers"} | {f"/agv_{i}/{k}" for i in range(AGENTS) for k in ("pose", "goal")}
    assert shown["/map"]["Durability Policy"] == "Transient Local"  # else a late RViz never gets the map
    assert shown["/agv_0/pose"]["Reliability Policy"] == "Best Effort"  # as the sim publishes them


def test_bag_type_hashes_are_those_of_the_installed_types(recorded, ros_probe):
    """`ros2 bag play` and Foxglove match a topic's type by its RIHS01 hash: the bag's (from the
    rosbags type store) must be the one rclpy's own publishers announce."""
    meta = yaml.safe_load((recorded["bag"] / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    in_bag = {t["topic_metadata"]["type"]: t["topic_metadata"]["type_description_hash"]
              for t in meta["topics_with_message_count"]}
    for k, spec in enumerate({s.type_name: s for s in topics.TOPICS}.values()):
        name = f"/hash_probe_{k}"
        ros_probe.node.create_publisher(spec.msg_type, name, spec.qos)
        (info,) = ros_probe.node.get_publishers_info_by_topic(name)
        if spec.type_name in in_bag:
            assert in_bag[spec.type_name] == "RIHS01_" + bytes(info.topic_type_hash.value).hex(), spec.type_name
    assert len(in_bag) >= 7
