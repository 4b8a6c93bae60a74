"""rosbag2 bags in MCAP: writing a run's raw messages (pico_ros.recorder) and reading its results
back (`pico replay --bag`), with the rosbags library, so that no ROS install is needed and the
layout is rosbag2's own: DIR/metadata.yaml (version 9: topics with their message counts, types,
cdr serialization, offered QoS profiles, custom_data) and DIR/<DIR's name>.mcap (ros2msg
schemas with their RIHS01 type hashes, cdr messages), as `ros2 bag info/play` and Foxglove read.

A run's results come from the sim's /diagnostics (pico_msgs_py.metrics): each episode ends with one
"pico: pico_sim" status holding done=1 and the episode's metrics; `pico run` also puts the suite
cell (size, agents, density) in custom_data, since the density of a pico-saved instance is its
folder's nominal one, which the map alone does not give.
"""
from __future__ import annotations

from pathlib import Path

import yaml

VERSION = 9
TYPESTORE = "ROS2_JAZZY"
CELL_KEYS = ("pico.size", "pico.agents", "pico.density")


class BagError(ValueError):
    """A folder that is not a readable rosbag2 bag, or a bag without a run's results."""


def _qos(profile):
    """rosbags' Qos from an rclpy QoSProfile (the policies' values are rmw's in both)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def t(d) -> QosTime:
        ns = int(d.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    return Qos(QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
               QosDurability(int(profile.durability)), t(profile.deadline), t(profile.lifespan),
               QosLiveliness(int(profile.liveliness)), t(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


class BagWriter:
    """One rosbag2 MCAP bag; a topic's connection is added with its publishers' offered QoS."""

    def __init__(self, bag_dir: str | Path, custom_data: dict | None = None):
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        from rosbags.typesys import Stores, get_typestore

        self.typestore = get_typestore(getattr(Stores, TYPESTORE))
        try:
            self.writer = Writer(Path(bag_dir), version=VERSION, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
        except WriterError as e:
            raise OSError(f"bag {bag_dir}: {e}") from None
        for k, v in (custom_data or {}).items():
            self.writer.set_custom_data(str(k), str(v))
        self.conns: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def has(self, topic: str) -> bool:
        return topic in self.conns

    def add_topic(self, topic: str, type_name: str, offered_qos) -> None:
        self.conns[topic] = self.writer.add_connection(topic, type_name, typestore=self.typestore,
                                                       offered_qos_profiles=[_qos(q) for q in offered_qos])
        self.counts[topic] = 0

    def write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self.writer.write(self.conns[topic], stamp_ns, data)
        self.counts[topic] += 1

    def close(self) -> dict[str, int]:
        """Writes the MCAP summary and metadata.yaml; returns the message count per topic."""
        self.writer.close()
        return dict(self.counts)

    def abort(self) -> None:
        self.writer.abort()


def metadata(bag_dir: str | Path) -> dict:
    """metadata.yaml's rosbag2_bagfile_information."""
    path = Path(bag_dir) / "metadata.yaml"
    try:
        return yaml.safe_load(path.read_text())["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as e:
        raise BagError(f"{bag_dir}: not a rosbag2 bag ({type(e).__name__}: {e})") from None


def message_counts(bag_dir: str | Path) -> dict[str, int]:
    return {t["topic_metadata"]["name"]: int(t["message_count"]) for t in metadata(bag_dir)["topics_with_message_count"]}


def episode_records(bag_dir: str | Path) -> tuple[list[dict], dict]:
    """The sim's final metrics of each episode in the bag (in order), and the last /map's grid
    shape and obstacle density."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import OccupancyGrid
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    from pico_msgs_py import GridMap, Metrics, SchemaError
    from pico_msgs_py import topics as t

    finals: dict[int, dict] = {}
    grid = None
    try:
        with Reader(Path(bag_dir)) as reader:
            conns = [c for c in reader.connections if c.topic in (t.DIAGNOSTICS, t.MAP)]
            for conn, _, raw in reader.messages(connections=conns):
                if conn.topic == t.MAP:
                    grid = GridMap.from_msg(deserialize_message(raw, OccupancyGrid)).grid
                    continue
                for m in Metrics.from_msg(deserialize_message(raw, DiagnosticArray)):
                    if m.source == t.SIM_NODE and m.values.get("done") == 1:
                        finals[m.episode] = m.values
    except (OSError, SchemaError) as e:
        raise BagError(f"{bag_dir}: {e}") from None
    except Exception as e:  # noqa: BLE001 - rosbags' errors for a damaged bag: one line, not a traceback
        raise BagError(f"{bag_dir}: unreadable bag ({type(e).__name__}: {e})") from None
    shape = {} if grid is None else {"size": int(max(grid.shape)), "density": round(float(grid.mean()), 2)}
    return [finals[k] for k in sorted(finals)], shape


def run_results(bag_dir: str | Path) -> dict:
    """`pico run`'s results (planner, cells with the metrics' means over the episodes) from a bag."""
    from sim.metrics import FIELDS, aggregate

    records, shape = episode_records(bag_dir)
    if not records:
        raise BagError(f"{bag_dir}: no finished episode on {'/diagnostics'} (the sim's done=1 metrics)")
    missing = sorted({f for r in records for f in FIELDS if f not in r})
    if missing:
        raise BagError(f"{bag_dir}: the sim's final metrics lack {missing} (a bag from an older pico-sim?)")
    custom = metadata(bag_dir).get("custom_data") or {}
    if all(k in custom for k in CELL_KEYS):
        cell = {"size": int(custom["pico.size"]), "agents": int(custom["pico.agents"]),
                "density": float(custom["pico.density"])}
    else:
        cell = {"size": shape.get("size", 0), "agents": int(records[0]["agents"]), "density": shape.get("density", 0.0)}
    return {"planner": "pico-ros", "cells": [{**cell, **aggregate(records)}]}
