"""Models and model files of instruments that measure (point, distance), from the paper robot."""
from __future__ import annotations

from pathlib import Path

from rvcal_ros.model import load_model
from rvcal_ros.model.robot import model_from_dict

from ros_helpers import MODEL

POINT_TOPIC = '/tracker/point'
DISTANCE_TOPIC = '/tracer/range'


def paper_variant(kind: str, topic: str | None = None):
    """
    Return the paper robot with a point or distance instrument, its own parameters free.

    No priors; a distance station at the paper's pivot, 250 mm at zero reading. ``topic``:
    the measurement topic (none by default).
    """
    m = load_model(MODEL)
    robot = [n for n in m.free if m.layout.param(n).group in ('joint', 'tool')]
    d = m.to_dict()
    for k in ('pivot', 'bar_length', 'bars', 'setups', 'cups'):
        d.pop(k, None)
    d['uncertainty'] = {}
    d['free'] = robot
    if kind == 'point':
        d['measurement'] = {'type': 'point', 'sigma_mm': 0.05, 'frame': 'auto'}
    else:
        d['measurement'] = {'type': 'distance', 'sigma_mm': 0.02}
        d['pivot'] = {'x': 417.0, 'y': 0.0, 'z': 30.0}
        d['length0'] = 250.0
        d['free'] = robot + ['pivot.x', 'pivot.z']
    if topic is not None:
        d['measurement']['topic'] = topic
    return model_from_dict(d, f'paper_{kind}')


def instrument_model(tmp, kind: str, sigma_mm: float = 0.05, topic: str | None = None
                     ) -> str:
    """Write the paper robot measured by a ``point`` or ``distance`` instrument; its path."""
    m = load_model(MODEL)
    d = m.to_dict()
    robot = [n for n in m.free if m.layout.param(n).group in ('joint', 'tool')]
    d['uncertainty'] = {k: v for k, v in (d.get('uncertainty') or {}).items()
                        if m.layout.param(k).group in ('joint', 'tool')}
    for key in ('bar_length', 'bars', 'setups', 'cups'):
        d.pop(key, None)
    if kind == 'point':
        d.pop('pivot', None)
        d['measurement'] = {'type': 'point', 'sigma_mm': sigma_mm, 'frame': 'auto',
                            'topic': topic or POINT_TOPIC}
        d['free'] = robot
    else:
        d['measurement'] = {'type': 'distance', 'sigma_mm': sigma_mm,
                            'topic': topic or DISTANCE_TOPIC}
        d['free'] = robot + ['pivot.x', 'pivot.z']
    model = model_from_dict(d, f'paper_{kind}')
    path = Path(tmp) / f'paper_{kind}.yaml'
    path.write_text(model.to_yaml(), encoding='utf-8')
    load_model(path)                                # what the nodes will read
    return str(path)
