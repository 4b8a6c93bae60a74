"""visualization_msgs/MarkerArray of the scene for RViz (fixed frame "map").

Namespaces start with "pico.markers/1" (the schema name and version):
  agents    SPHERE_LIST, one colour per agent
  goals     CUBE_LIST, the agent's colour, smaller
  links     LINE_LIST agent -> goal
  heads     SPHERE_LIST, a translucent halo around each CBRP head (from the beacons)
  clusters  LINE_LIST, the square field of view of each head
(No per-agent text labels: 64 TEXT markers cost more than the rest of a tick's publishing.)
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
    """pos, goals (N, 2) cells; roles: agent id -> CBRP role name (from the cluster messages), optional."""
    pos, goals, roles = np.asarray(pos), np.asarray(goals), roles or {}
    res, header = frame.resolution, Header(stamp=tick_time(tick), frame_id=FRAME)
    xy = lambda cells: np.stack(frame.cell_to_xy(cells[:, 0], cells[:, 1]), -1).tolist() if len(cells) else []
    pxy, gxy = xy(pos), xy(goals)
    clear = Marker(header=header, action=Marker.DELETEALL)
    agents = _marker(header, "agents", 0, Marker.SPHERE_LIST, 0.7 * res)
    heads = _marker(header, "heads", 0, Marker.SPHERE_LIST, 0.95 * res)
    goal_m = _marker(header, "goals", 0, Marker.CUBE_LIST, 0.35 * res)
    links = _marker(header, "links", 0, Marker.LINE_LIST, 0.04 * res)
    clusters = _marker(header, "clusters", 0, Marker.LINE_LIST, 0.06 * res)
    colors = [agent_color(i) for i in range(len(pxy))]
    agents.points = [Point(x=x, y=y, z=0.35 * res) for x, y in pxy]
    agents.colors = colors
    goal_m.points = [Point(x=x, y=y, z=0.2 * res) for x, y in gxy]
    goal_m.colors = colors
    for (px, py), (gx, gy), col in zip(pxy, gxy, colors):
        links.points += [Point(x=px, y=py, z=0.05 * res), Point(x=gx, y=gy, z=0.05 * res)]
        links.colors += [col, col]
    h = fov / 2 * res
    for i, (x, y) in enumerate(pxy):
        if roles.get(i) != "head":
            continue
        # A translucent halo on the head and the square of its field of view, in map metres.
        heads.points.append(Point(x=x, y=y, z=0.35 * res))
        heads.colors.append(agent_color(i, 0.35))
        c = [(x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)]
        for a, b in zip(c, c[1:] + c[:1]):
            clusters.points += [Point(x=a[0], y=a[1], z=0.02), Point(x=b[0], y=b[1], z=0.02)]
            clusters.colors += [colors[i], colors[i]]
    return MarkerArray(markers=[clear, agents, goal_m, links] + ([heads, clusters] if heads.points else []))
