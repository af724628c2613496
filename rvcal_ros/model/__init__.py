"""
The robot model: parameter layout, conventions, model files, ball-centre kinematics.

    layout.py       every calibratable quantity, named, with its unit kind and prior
    conventions.py  dh / mdh / urdf chains as lists of elementary motions
    robot.py        Model, model files (load, validate, save)
    kinematics.py   E(q; p) and its analytic Jacobians, vectorised over poses
"""
from .layout import ANGLE_FIELDS
from .robot import (DEFAULT_INSTRUMENT, INSTRUMENT_KEYS, Cup, InstrumentKeys, Model,
                    load_model, model_from_dict, model_from_yaml, register_instrument)
from ..errors import ModelError

__all__ = ['ANGLE_FIELDS', 'Cup', 'DEFAULT_INSTRUMENT', 'INSTRUMENT_KEYS', 'InstrumentKeys',
           'Model', 'ModelError', 'load_model', 'model_from_dict', 'model_from_yaml',
           'register_instrument']
