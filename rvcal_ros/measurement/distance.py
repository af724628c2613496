"""
A distance instrument: a telescoping ball-bar, a laser tracer, a wire encoder.

More in docs/modules.md, ``rvcal_ros/measurement/distance.py``.
"""
from __future__ import annotations

import numpy as np

from ..model import InstrumentKeys
from ..model.kinematics import forward
from .ballbar import pivot_markers, sphere_rows
from .base import M_TO_MM, Measurement, Rows, setup_index
from .markers import LINE_LIST, MM, color, marker, point_m


class Distance(Measurement):
    """|E - D_s| = L0_s + m at every pose (see the module's text)."""

    name = 'distance'
    k = 1
    value_names = ('distance',)
    keys = InstrumentKeys(frozenset({'type', 'topic', 'sigma_mm', 'relative'}), 'stations',
                          True)
    # sensor_msgs/msg/Range: radiation_type (uint8), field_of_view, min_range, max_range,
    # range (m), variance (float32)
    message_type = 'sensor_msgs/msg/Range'
    parts = (('<B', 1), ('<5f', 4))
    default_topic = '/instrument/range'
    import_needs = ('--pivot',)
    import_flags = ('--pivot', '--sigma-mm', '--topic-measure', '--length0', '--relative')
    summary = 'a telescoping ball-bar or laser tracer (a reading per pose)'

    def import_model(self, d, given, sigma_mm):
        super().import_model(d, given, sigma_mm)
        d['measurement']['relative'] = bool(given.get('--relative'))
        if given.get('--length0') is not None:
            d['length0'] = float(given['--length0'])

    def values_of(self, fields):
        return np.array([fields[4]], dtype=float) * M_TO_MM

    def fields_of(self, v, like=None):
        """Return a Range's fields: ``like``'s (a sample's) or an infrared one's, the range v."""
        rt, fov, lo, hi, _, var = like if like is not None else (1, 0.0, 0.0, float('inf'),
                                                                 0.0, 0.0)
        return (int(rt), fov, lo, hi, float(v[0]) / M_TO_MM, var)

    def rows(self, model, q, setup, values, vector, jacobians=True, columns=None) -> Rows:
        out = sphere_rows(model, q, setup, vector, model.layout.length0s, values, jacobians,
                          columns)
        if values is None:
            out.r = np.zeros_like(out.r)           # the model's own reading
        return out

    def predict(self, model, q, setup=None, vector=None):
        vec = model.vector if vector is None else vector
        return sphere_rows(model, q, setup, vec, model.layout.length0s, None, False, None).r

    def label(self, model, direction):
        params = [model.layout.param(k) for k in direction]
        if not any(p.group == 'length0' for p in params):
            return None
        if all(p.group == 'length0' for p in params):
            who = ', '.join(p.owner or 'the station' for p in params)
            return f'length at zero reading of {who} has no effect'
        return ('uniform scale of every length against the length at zero reading '
                '(length0): the readings barely change')

    def held_last(self, model, name):
        return model.layout.param(name).group == 'length0'

    def markers(self, model, frame, q=None, setup=None, values=None) -> list[dict]:
        """Return a sphere per station (and its name), and each pose's measured range."""
        out = pivot_markers(model, frame, 'stations', (0.2, 0.7, 1), 'station')
        if q is None or values is None or not len(q):
            return out
        s = setup_index(model, len(q), setup)
        E = forward(model, q, jacobians=False).E
        D = model.vector[model.layout.pivots][s]
        L0 = model.vector[model.layout.length0s][s]
        u = (E - D) / np.maximum(np.linalg.norm(E - D, axis=1), 1e-12)[:, None]
        tip = D + (L0 + np.asarray(values, dtype=float).reshape(-1))[:, None] * u
        pts = []
        for a, b in zip(D, tip):
            pts += [point_m(a), point_m(b)]
        out.append(marker(frame, 'ranges', 0, LINE_LIST, scale_m=0.5 * MM,
                          color=color(0.2, 0.7, 1, 0.6), points=pts))
        return out
