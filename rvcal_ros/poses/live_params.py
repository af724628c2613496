"""
The live calibrator's parameter values, validated (ROS-free).

The node declares its parameters with these ranges and judges every value, at start and
at run time, with these functions: a bad value raises
:class:`rvcal_ros.errors.ParameterError` with the one line the node says.
"""
from __future__ import annotations

import math

import yaml

from ..errors import ParameterError
from ..yamlfile import load_yaml

DEFAULT_TARGET_STD = 0.05          # deg or mm, per free parameter
MAX_TARGET_STD = 1000.0
MAX_TARGET_ACCURACY = 1000.0       # mm
MAX_MIN_POSES = 100000


def parse_target_std(value, free: list[str]) -> dict[str, float]:
    """
    One number for every free parameter, or a YAML/JSON map name -> value.

    The map form (a string) is deprecated in favour of ``target_std.<name>`` doubles.
    """
    if isinstance(value, bool):
        raise ParameterError('target_std must be a number or a map name: value')
    if isinstance(value, (int, float)):
        table = {'default': value}
    elif isinstance(value, str):
        try:
            table = load_yaml(value)
        except yaml.YAMLError:
            raise ParameterError(f'target_std {value!r} is neither a number nor a '
                                 f'YAML/JSON map name: value') from None
        if isinstance(table, (int, float)) and not isinstance(table, bool):
            table = {'default': table}
        if not isinstance(table, dict):
            raise ParameterError(f'target_std {value!r} must be a number or a map '
                                 f'name: value')
    else:
        raise ParameterError(f'target_std must be a number or a map name: value, '
                             f'got {value!r}')
    unknown = [k for k in table if k != 'default' and k not in free]
    if unknown:
        raise ParameterError(f'target_std names {unknown[0]!r}, which is not a free '
                             f'parameter of the model')
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) \
                or not math.isfinite(v) or v <= 0 or v > MAX_TARGET_STD:
            raise ParameterError(f'target_std for {k} must be a positive number '
                                 f'(at most {MAX_TARGET_STD:g}), got {v!r}')
    default = float(table.get('default', DEFAULT_TARGET_STD))
    return {n: float(table.get(n, default)) for n in free}


def resolve_targets(default, per_name: dict, free: list[str]) -> dict[str, float]:
    """Targets from ``target_std`` and the ``target_std.<name>`` values (0: the default)."""
    targets = parse_target_std(default, free)
    for name, v in per_name.items():
        if name not in free:
            raise ParameterError(f'target_std.{name}: {name} is not a free parameter')
        if isinstance(v, bool) or not isinstance(v, (int, float)) \
                or not math.isfinite(v) or v < 0 or v > MAX_TARGET_STD:
            raise ParameterError(f'target_std.{name} must be a number in [0, '
                                 f'{MAX_TARGET_STD:g}] (0: use target_std), got {v!r}')
        if v > 0:
            targets[name] = float(v)
    return targets


def check_min_poses(v) -> int:
    """Return a valid ``min_poses`` (0: identifiable parameters + 1)."""
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_MIN_POSES:
        raise ParameterError(f'min_poses must be an integer in [0, {MAX_MIN_POSES}], '
                             f'got {v!r}')
    return v


def check_target_accuracy(v) -> float:
    """Return a valid ``target_accuracy`` (mm)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not \
            0 < v <= MAX_TARGET_ACCURACY:
        raise ParameterError(f'target_accuracy must be a distance in (0, '
                             f'{MAX_TARGET_ACCURACY:g}] mm')
    return float(v)


def check_target_names(names, free: list[str], model_name: str) -> None:
    """Refuse a ``target_std.<name>`` given for a name that is not a free parameter."""
    typo = [k for k in names if k.startswith('target_std.')
            and k[len('target_std.'):] not in free]
    if typo:
        raise ParameterError(f'parameter {typo[0]}: {typo[0][len("target_std."):]} is '
                             f'not a free parameter of model {model_name}')


def check_urdf_inputs(p: dict) -> None:
    """Refuse the ball, pivot and bar_length of a model built from a URDF, if invalid."""
    for key in ('ball', 'pivot'):
        v = p[key]
        if not isinstance(v, (list, tuple)) or len(v) != 3 or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise ParameterError(f'parameter {key} must be three numbers [x, y, z] in '
                                 f'mm, got {v!r}')
    bar = p['bar_length']
    if isinstance(bar, bool) or not isinstance(bar, (int, float)) or not bar > 0:
        raise ParameterError(f'parameter bar_length must be a positive length in mm, '
                             f'got {bar!r}')
