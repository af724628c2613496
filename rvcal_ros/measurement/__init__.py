"""
Measurement types: what an instrument gives per pose, one module each.

    base.py      the interface every type implements (:class:`Measurement`) and the
                 rows it gives (:class:`Rows`)
    ballbar.py   a fixed ball-bar: |E - D| = L, nothing measured (the default)
    distance.py  a telescoping ball-bar, laser tracer: |E - D_s| = L0_s + m
    point.py     a laser tracker, motion capture: R E + t = p (3 rows), sensor frame fitted
    markers.py   the Marker-shaped dicts each type draws itself with

A new instrument is a new module with a :class:`Measurement` subclass, added to
:data:`TYPES`, and the keys its model file takes in
:data:`rvcal_ros.model.INSTRUMENT_KEYS` (the model package reads model files and sits
below this one); a model file selects it with ``measurement: {type: <name>}``.
"""
from .ballbar import BallBar, project_to_loop
from .base import Measurement, Rows, setup_index
from ..errors import MeasurementError
from .distance import Distance
from .point import Point, register

TYPES: dict[str, Measurement] = {t.name: t for t in (BallBar(), Distance(), Point())}


def measurement_of(model) -> Measurement:
    """Return the measurement type of a model (its ``measurement.type``)."""
    return TYPES[model.measurement.type]


__all__ = ['BallBar', 'Distance', 'Measurement', 'MeasurementError', 'Point', 'Rows', 'TYPES',
           'measurement_of', 'project_to_loop', 'register', 'setup_index']
