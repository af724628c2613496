"""
Marker-shaped dicts, the primitives every instrument draws itself with.

Laid out as visualization_msgs/msg/Marker, in metres (REP 103); positions are given in
file units (mm). :mod:`rvcal_ros.output.markers` adds the captured balls and the next
target to what a measurement type draws.
"""
from __future__ import annotations

SPHERE, LINE_LIST, SPHERE_LIST, TEXT_VIEW_FACING = 2, 5, 7, 9   # visualization_msgs/Marker
ADD = 0
MM = 1e-3                                           # file units (mm) -> metres
BALL_MM = 12.0                                      # drawn ball diameter
PIVOT_MM = 25.0


def point_m(p) -> dict:
    """Return a geometry_msgs/Point-shaped dict in metres of a point in mm."""
    return {'x': float(p[0]) * MM, 'y': float(p[1]) * MM, 'z': float(p[2]) * MM}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    """Return a std_msgs/ColorRGBA-shaped dict."""
    return {'r': float(r), 'g': float(g), 'b': float(b), 'a': float(a)}


def marker(frame: str, ns: str, mid: int, kind: int, position=(0.0, 0.0, 0.0),
           scale_m: float = 0.01, color: dict | None = None, **extra) -> dict:
    """Return one Marker-shaped dict (position in mm; scale in m)."""
    m = {'header': {'frame_id': frame}, 'ns': ns, 'id': int(mid), 'type': kind,
         'action': ADD,
         'pose': {'position': point_m(position) if kind != SPHERE_LIST else
                  {'x': 0.0, 'y': 0.0, 'z': 0.0},
                  'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}},
         'scale': {'x': scale_m, 'y': scale_m, 'z': scale_m},
         'color': color or {'r': 1.0, 'g': 1.0, 'b': 1.0, 'a': 1.0}, 'points': [],
         'colors': [], 'text': '',
         'frame_locked': False}
    m.update(extra)
    return m
