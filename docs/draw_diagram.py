"""Draws docs/processes.png: the processes of `pico run` and the topics between them.

The topic labels come from pico_msgs_py.topics (TOPICS: names, publishers, subscribers), so the
picture follows the code; a test checks that every topic of TOPICS is on it. Run from the
repository root: `.venv/bin/python docs/draw_diagram.py` (writes docs/processes.png).
"""
from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from pico_msgs_py import topics as t  # noqa: E402


def _when(name: str) -> str:
    spec = t.TOPIC_BY_NAME[name]
    return f" ({spec.only_when})" if spec.only_when else ""


# (from, to, topics): every topic of t.TOPICS appears once at least.
EDGES = [
    ("sim", "agents", [t.MAP, t.CLOCK, "/agv_<id>/tick", "/agv_<id>/goal"]),
    ("agents", "sim", ["/agv_<id>/cmd", "/agv_<id>/intent", t.CLUSTER + " (roles, for the markers)"]),
    ("agents", "agents", [t.STATES, t.BEACONS, t.CLUSTER, t.BROADCAST, t.CLAIMS, t.PUSHES, t.REPORTS]),
    ("sim", "tools", ["/agv_<id>/pose", "/agv_<id>/exec", "/agv_<id>/goal", t.MAP, t.MARKERS, t.DIAGNOSTICS,
                      "/agv_<id>/obs"]),
    ("agents", "tools", [t.DIAGNOSTICS]),
    ("bus", "recorder", ["every topic of the run"]),
]


def topics_drawn() -> set[str]:
    return {name.split(" ")[0] for _, _, names in EDGES for name in names if name.startswith("/")}


def _label(names) -> str:
    return "\n".join(n + (_when(n) if n in t.TOPIC_BY_NAME else "") for n in names)


def _box(ax, x, y, w, h, title, body, color):
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.15",
                                fc=color, ec="#333333", lw=1.2))
    ax.text(x + w / 2, y + h - 0.25, title, ha="center", va="top", fontsize=11, weight="bold")
    ax.text(x + w / 2, y + h - 0.75, body, ha="center", va="top", fontsize=8.5, family="monospace")


def _arrow(ax, a, b, text, tx, ty, rad=0.0, ha="center"):
    ax.add_patch(FancyArrowPatch(a, b, arrowstyle="-|>", mutation_scale=16, lw=1.4, color="#444444",
                                 connectionstyle=f"arc3,rad={rad}"))
    ax.text(tx, ty, text, ha=ha, va="center", fontsize=8, family="monospace",
            bbox=dict(fc="white", ec="none", alpha=0.85, pad=1.5))


def draw(out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(13, 7.6))
    ax.set_xlim(0, 13)
    ax.set_ylim(0, 7.6)
    ax.axis("off")
    ax.text(6.5, 7.35, "pico run: one ROS 2 domain on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)",
            ha="center", fontsize=12, weight="bold")
    _box(ax, 0.3, 3.2, 3.2, 2.6, "sim process", "pico_ros.sim_node\nnode /pico_sim\n\nmap, step rules,\n"
         "late moves,\nmetrics, shield", "#dbe9f6")
    _box(ax, 8.6, 3.2, 4.1, 2.6, "agent processes (--procs)", "pico_ros.agent_host\nnodes /agv_<id>/pico_agent\n"
         "one model per process\n\nobserve, encode, CBRP,\nmessages, decide", "#e2f0d9")
    _box(ax, 0.3, 0.3, 3.9, 1.9, "tools", "RViz (params/pico.rviz)\nros2 topic / bag, Foxglove\n"
         "rclpy graph API", "#fbe5d6")
    _box(ax, 8.6, 0.3, 4.1, 1.9, "recorder (pico run --bag)", "pico_ros.recorder\nnode /pico_recorder\n"
         "rosbag2 MCAP -> pico replay", "#eeeeee")
    _arrow(ax, (3.5, 5.2), (8.6, 5.2), _label(EDGES[0][2]), 6.05, 6.05)
    _arrow(ax, (8.6, 3.8), (3.5, 3.8), _label(EDGES[1][2]), 6.05, 3.35)
    ax.add_patch(FancyArrowPatch((12.4, 5.8), (8.9, 5.8), arrowstyle="-|>", mutation_scale=14, lw=1.4,
                                 color="#444444", connectionstyle="arc3,rad=0.75"))
    ax.text(10.65, 6.45, "agent <-> agent\n" + _label(EDGES[2][2]), ha="center", va="center", fontsize=8,
            family="monospace")
    _arrow(ax, (1.9, 3.2), (1.9, 2.2), _label(EDGES[3][2]), 3.3, 2.55, ha="left")
    _arrow(ax, (9.2, 3.2), (3.6, 2.0), _label(EDGES[4][2]), 7.2, 2.45)
    _arrow(ax, (10.6, 3.2), (10.6, 2.2), _label(EDGES[5][2]), 11.7, 2.7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


if __name__ == "__main__":
    print(draw(ROOT / "docs" / "processes.png"))
