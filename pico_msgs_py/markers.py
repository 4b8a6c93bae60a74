"""visualization_msgs/MarkerArray of the scene for RViz (fixed frame "map").

Namespaces start with "pico.markers/1" (the schema name and version):
  agents    SPHERE_LIST, one colour per agent (heads drawn larger)
  goals     CUBE_LIST, the agent's colour, smaller
  links     LINE_LIST agent -> goal
  clusters  LINE_LIST, the square field of view of each CBRP head
  labels    TEXT_VIEW_FACING agent ids
Each array starts with DELETEALL so agents of a previous episode disappear.
"""
from __future__ import annotations

import colorsys

import numpy as np
from geometry_msgs.msg import Point, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .grid import FRAME, GridFrame, tick_time

NS = "pico.markers/1"


def agent_color(agent: int, alpha: float = 1.0) -> ColorRGBA:
    # Golden-ratio hues: neighbouring ids get distinct colours.
    r, g, b = colorsys.hsv_to_rgb((agent * 0.618034) % 1.0, 0.75, 0.95)
    return ColorRGBA(r=r, g=g, b=b, a=alpha)


def _marker(header: Header, ns: str, mid: int, kind: int, scale: float) -> Marker:
    m = Marker(header=header, ns=f"{NS} {ns}", id=mid, type=kind, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale = Vector3(x=scale, y=scale, z=scale)
    return m


def scene_markers(frame: GridFrame, tick: int, pos, goals, roles: dict | None = None,
                  fov: int = 11) -> MarkerArray:
    """pos, goals (N, 2) cells; roles: agent id -> CBRP role name (from the beacons), optional."""
    pos, goals, roles = np.asarray(pos), np.asarray(goals), roles or {}
    res, header = frame.resolution, Header(stamp=tick_time(tick), frame_id=FRAME)
    pt = lambda rc, z=0.0: Point(x=frame.cell_to_xy(*rc)[0], y=frame.cell_to_xy(*rc)[1], z=z * res)
    clear = Marker(header=header, action=Marker.DELETEALL)
    agents = _marker(header, "agents", 0, Marker.SPHERE_LIST, 0.7 * res)
    goal_m = _marker(header, "goals", 0, Marker.CUBE_LIST, 0.35 * res)
    links = _marker(header, "links", 0, Marker.LINE_LIST, 0.04 * res)
    clusters = _marker(header, "clusters", 0, Marker.LINE_LIST, 0.06 * res)
    labels = []
    for i, (p, g) in enumerate(zip(pos.tolist(), goals.tolist())):
        col = agent_color(i)
        agents.points.append(pt(p, 0.35))
        agents.colors.append(col)
        goal_m.points.append(pt(g, 0.2))
        goal_m.colors.append(col)
        links.points += [pt(p, 0.05), pt(g, 0.05)]
        links.colors += [agent_color(i, 0.5)] * 2
        t = _marker(header, "labels", i, Marker.TEXT_VIEW_FACING, 0.5 * res)
        t.pose.position = pt(p, 0.9)
        t.color, t.text = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0), f"{i}:{roles.get(i, '')[:1]}"
        labels.append(t)
        if roles.get(i) == "head":
            # The square around the head's field of view, in map metres.
            x, y = frame.cell_to_xy(*p)
            h = fov / 2 * res
            c = [(x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)]
            for a, b in zip(c, c[1:] + c[:1]):
                clusters.points += [Point(x=a[0], y=a[1], z=0.02), Point(x=b[0], y=b[1], z=0.02)]
                clusters.colors += [col, col]
    out = [clear, agents, goal_m, links] + ([clusters] if clusters.points else []) + labels
    return MarkerArray(markers=out)
