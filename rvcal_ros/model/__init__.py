"""
The robot model: parameter layout, conventions, model files, ball-centre kinematics.

    layout.py       every calibratable quantity, named, with its unit kind and prior
    conventions.py  dh / mdh / urdf chains as lists of elementary motions
    robot.py        Model, model files (load, validate, save)
    kinematics.py   E(q; p) and its analytic Jacobians, vectorised over poses
"""
from .layout import ANGLE, ANGLE_FIELDS, LENGTH, Layout, Param
from .robot import (CONVENTIONS, DEFAULT_CUP_TILT_DEG, DEFAULT_INSTRUMENT, DEFAULT_NOISE_DEG,
                    INSTRUMENT_KEYS, JOINT_FIELDS, Cup, InstrumentKeys, Model, Setup,
                    all_param_names, load_model, model_from_dict, model_from_yaml,
                    register_instrument)
from ..errors import ModelError

__all__ = ['ANGLE', 'ANGLE_FIELDS', 'CONVENTIONS', 'Cup', 'DEFAULT_CUP_TILT_DEG',
           'DEFAULT_INSTRUMENT', 'DEFAULT_NOISE_DEG', 'INSTRUMENT_KEYS', 'InstrumentKeys',
           'JOINT_FIELDS', 'LENGTH', 'Layout', 'Model', 'ModelError', 'Param', 'Setup',
           'all_param_names', 'load_model', 'model_from_dict', 'model_from_yaml',
           'register_instrument']
