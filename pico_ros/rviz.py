"""params/pico.rviz, the RViz 2 view of a run, written from pico_msgs_py.topics so that its topic
names and QoS cannot drift (a test compares the file with rviz_config()).

It shows the map (/map, latched), the scene markers (/pico/markers: agents, goals, links, CBRP
heads and their fields of view), and each agent's pose and goal (/agv_<id>/pose, /agv_<id>/goal)
for the default run's 16 agents, top-down on the fixed frame "map". Regenerate after changing
the topics: `python -m pico_ros.rviz > params/pico.rviz`. Open with
`rviz2 -d params/pico.rviz --ros-args -p use_sim_time:=true` (the stamps are sim time, /clock).
"""
from __future__ import annotations

import sys

import yaml

from pico_msgs_py import topics as t
from pico_msgs_py.grid import FRAME

AGENTS = 16  # pico run's default instance


def _topic(name: str, qos) -> dict:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    return {"Value": name, "Depth": int(qos.depth), "History Policy": "Keep Last",
            "Reliability Policy": "Reliable" if qos.reliability == ReliabilityPolicy.RELIABLE else "Best Effort",
            "Durability Policy": ("Transient Local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                  else "Volatile")}


def _pose(name: str, topic: str, qos, color: str, shape: str) -> dict:
    return {"Class": "rviz_default_plugins/Pose", "Name": name, "Enabled": True, "Topic": _topic(topic, qos),
            "Shape": shape, "Color": color, "Axes Length": 0.6, "Axes Radius": 0.1,
            "Shaft Length": 0.4, "Shaft Radius": 0.08, "Head Length": 0.25, "Head Radius": 0.15}


def rviz_config(n_agents: int = AGENTS) -> dict:
    displays = [
        {"Class": "rviz_default_plugins/Grid", "Name": "Grid", "Enabled": True, "Reference Frame": "<Fixed Frame>",
         "Plane Cell Count": 64, "Cell Size": 1, "Offset": {"X": 0, "Y": 0, "Z": 0}, "Plane": "XY",
         "Color": "100; 100; 100", "Alpha": 0.3},
        {"Class": "rviz_default_plugins/Map", "Name": "Map", "Enabled": True, "Topic": _topic(t.MAP, t.LATCHED_QOS),
         "Update Topic": {"Value": f"{t.MAP}_updates"}, "Color Scheme": "map", "Alpha": 0.8, "Draw Behind": True},
        {"Class": "rviz_default_plugins/MarkerArray", "Name": "PICO scene", "Enabled": True,
         "Topic": _topic(t.MARKERS, t.MARKERS_QOS), "Namespaces": {}},
        {"Class": "rviz_common/Group", "Name": "Poses", "Enabled": True,
         "Displays": [_pose(f"agv_{i} pose", t.pose_topic(i), t.SENSOR_QOS, "255; 25; 0", "Arrow")
                      for i in range(n_agents)]},
        {"Class": "rviz_common/Group", "Name": "Goals", "Enabled": False,
         "Displays": [_pose(f"agv_{i} goal", t.goal_topic(i), t.LATCHED_QOS, "0; 200; 0", "Axes")
                      for i in range(n_agents)]},
    ]
    return {
        "Panels": [{"Class": "rviz_common/Displays", "Name": "Displays", "Help Height": 0},
                   {"Class": "rviz_common/Time", "Name": "Time", "Experimental": False}],
        "Visualization Manager": {
            "Class": "", "Displays": displays, "Enabled": True,
            "Global Options": {"Fixed Frame": FRAME, "Background Color": "48; 48; 48", "Frame Rate": 30},
            "Tools": [{"Class": "rviz_default_plugins/Interact"}, {"Class": "rviz_default_plugins/MoveCamera"},
                      {"Class": "rviz_default_plugins/Select"}],
            "Views": {"Current": {"Class": "rviz_default_plugins/TopDownOrtho", "Name": "Current View",
                                  "Target Frame": "<Fixed Frame>", "Scale": 30, "X": 10, "Y": 10, "Angle": 0,
                                  "Near Clip Distance": 0.01, "Invert Z Axis": False}},
        },
        "Window Geometry": {"Width": 1200, "Height": 800, "Displays": {"collapsed": False}},
    }


HEADER = "# RViz 2 view of a PICO run, written by `python -m pico_ros.rviz` (pico_ros/rviz.py): do not edit\n"


def rviz_text(n_agents: int = AGENTS) -> str:
    return HEADER + yaml.safe_dump(rviz_config(n_agents), sort_keys=False, width=120)


if __name__ == "__main__":
    sys.stdout.write(rviz_text())
