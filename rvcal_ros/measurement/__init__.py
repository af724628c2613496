"""
Measurement types: what an instrument gives per pose, one module each.

More in docs/modules.md, ``rvcal_ros/measurement/__init__.py``.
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


def placement_word(model) -> str:
    """
    Return what the model's instrument calls a placement it was moved to: station or pivot.

    An instrument that measures (a tracker, a distance station) is re-stationed; a fixed
    ball-bar's bar is hung from a new pivot.
    """
    return 'station' if measurement_of(model).value_names else 'pivot'


__all__ = ['BallBar', 'Measurement', 'MeasurementError', 'Rows', 'TYPES', 'measurement_of',
           'placement_word', 'project_to_loop', 'register', 'setup_index']
