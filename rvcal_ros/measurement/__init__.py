"""
Measurement types: what an instrument gives per pose, one module each.

    base.py      the interface every type implements (:class:`Measurement`) and the
                 rows it gives (:class:`Rows`)
    ballbar.py   a fixed ball-bar: |E - D| = L, nothing measured (the default)
    distance.py  a telescoping ball-bar, laser tracer: |E - D_s| = L0_s + m
    point.py     a laser tracker, motion capture: R E + t = p (3 rows), sensor frame fitted
    ...          every other module of the package that defines a type (docs/measurements.md)
    markers.py   the Marker-shaped dicts each type draws itself with

A new instrument is a new module of this package with a :class:`Measurement` subclass
that sets a ``name``: it is found here (:data:`TYPES`, the modules in name order) and its
``keys`` registered with the model reader (:func:`rvcal_ros.model.register_instrument`,
the package below this one), so a model file selects it with
``measurement: {type: <name>}``. Callers ask :data:`TYPES` / :func:`measurement_of`;
nothing outside the type's module names it.
"""
import importlib
import pkgutil

from .ballbar import BallBar, project_to_loop
from .base import Measurement, Rows, setup_index
from ..errors import MeasurementError
from ..model import register_instrument
from .point import register


def _discover() -> dict[str, Measurement]:
    found = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        mod = importlib.import_module(f'{__name__}.{info.name}')
        for obj in vars(mod).values():
            if isinstance(obj, type) and issubclass(obj, Measurement) and obj.name \
                    and obj.__module__ == mod.__name__:
                found[obj.name] = obj()
    return found


TYPES: dict[str, Measurement] = _discover()
for _t in TYPES.values():
    register_instrument(_t.name, _t.keys)


def measurement_of(model) -> Measurement:
    """Return the measurement type of a model (its ``measurement.type``)."""
    return TYPES[model.measurement.type]


__all__ = ['BallBar', 'Measurement', 'MeasurementError', 'Rows', 'TYPES', 'measurement_of',
           'project_to_loop', 'register', 'setup_index']
