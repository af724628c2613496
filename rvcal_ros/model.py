"""Robot model files: load, validate, and map named parameters to a vector.

A model is the kinematic chain (standard or modified DH, optional Hayati beta), the
tool point E (ball centre in the last joint's frame), the pivot D (fixed ball centre in
the base frame) and the bar length L. Units are those of the file: millimetres and
degrees. Joint angles from ROS (radians) are converted at the boundary only.

Every parameter has a name: ``<joint>.theta_offset|d|a|alpha|beta``, ``tool.x|y|z``,
``pivot.x|y|z``, ``bar_length``. :class:`Model` keeps a flat vector of all of them in a
fixed order (:meth:`Model.param_names`); calibration works on a subset (``free``).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import RvcalError
from .yamlfile import read_yaml

JOINT_FIELDS = ('theta_offset', 'd', 'a', 'alpha', 'beta')
ANGLE_FIELDS = frozenset({'theta_offset', 'alpha', 'beta'})
CONVENTIONS = ('dh', 'mdh')
_TOP_KEYS = {'rvcal_model', 'name', 'convention', 'joints', 'tool', 'pivot', 'bar_length',
             'free', 'uncertainty', 'noise_deg', 'cups', 'description'}
_JOINT_KEYS = {'name', 'limits', *JOINT_FIELDS}
_CUP_KEYS = {'axis', 'tilt_deg'}
DEFAULT_CUP_TILT_DEG = 25.0        # paper: +-25 deg about two axes of each ball joint
DEFAULT_NOISE_DEG = 0.01


class ModelError(RvcalError):
    """A model file or model dictionary that cannot be used; the message names the key."""


@dataclass
class Cup:
    """Angular limit of one ball joint: the bar may tilt at most ``tilt_deg`` from ``axis``.

    ``axis`` is in the tool frame for the end ball (E) and in the base frame for the
    fixed ball (D); it points from the ball along the nominal bar direction.
    """
    axis: np.ndarray | None = None          # None: no limit checked
    tilt_deg: float = DEFAULT_CUP_TILT_DEG


@dataclass
class Model:
    name: str
    convention: str
    joint_names: list[str]
    vector: np.ndarray                       # every parameter, in file units, see param_names
    limits_deg: np.ndarray                   # (J, 2)
    free: list[str]
    uncertainty: dict[str, float] = field(default_factory=dict)
    noise_deg: float = DEFAULT_NOISE_DEG
    cups: dict[str, Cup] = field(default_factory=dict)
    description: str = ''

    # ----- parameter naming -------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def param_names(self) -> list[str]:
        return all_param_names(self.joint_names)

    def index(self, name: str) -> int:
        try:
            return self.param_names().index(name)
        except ValueError:
            raise ModelError(f'unknown parameter name {name!r}') from None

    def free_indices(self) -> np.ndarray:
        return np.array([self.index(n) for n in self.free], dtype=int)

    def get(self, name: str) -> float:
        return float(self.vector[self.index(name)])

    def is_angle(self, name: str) -> bool:
        return name.rsplit('.', 1)[-1] in ANGLE_FIELDS

    def with_vector(self, vector: np.ndarray, name: str | None = None) -> 'Model':
        m = copy.deepcopy(self)
        m.vector = np.asarray(vector, dtype=float).copy()
        if name is not None:
            m.name = name
        return m

    def with_values(self, values: dict[str, float], name: str | None = None) -> 'Model':
        v = self.vector.copy()
        for k, x in values.items():
            v[self.index(k)] = float(x)
        return self.with_vector(v, name)

    # ----- geometry in internal form ----------------------------------------------------
    def joint_table(self) -> np.ndarray:
        """(J, 5) array of theta_offset, d, a, alpha, beta (angles in degrees)."""
        return self.vector[:5 * self.n_joints].reshape(self.n_joints, 5)

    @property
    def tool(self) -> np.ndarray:
        j = 5 * self.n_joints
        return self.vector[j:j + 3]

    @property
    def pivot(self) -> np.ndarray:
        j = 5 * self.n_joints + 3
        return self.vector[j:j + 3]

    @property
    def bar_length(self) -> float:
        return float(self.vector[5 * self.n_joints + 6])

    def unit_scale(self) -> np.ndarray:
        """Per-parameter factor from file units to internal units (deg -> rad, mm -> mm)."""
        return np.array([math.pi / 180.0 if self.is_angle(n) else 1.0
                         for n in self.param_names()])

    # ----- serialisation ----------------------------------------------------------------
    def to_dict(self) -> dict:
        jt = self.joint_table()
        joints = []
        for i, jn in enumerate(self.joint_names):
            entry = {'name': jn}
            for k, f in enumerate(JOINT_FIELDS):
                if f == 'beta' and jt[i, k] == 0.0:
                    continue
                entry[f] = _clean(jt[i, k])
            entry['limits'] = [_clean(x) for x in self.limits_deg[i]]
            joints.append(entry)
        out = {
            'rvcal_model': 1,
            'name': self.name,
            'convention': self.convention,
            'joints': joints,
            'tool': dict(zip('xyz', (_clean(x) for x in self.tool))),
            'pivot': dict(zip('xyz', (_clean(x) for x in self.pivot))),
            'bar_length': _clean(self.bar_length),
            'free': list(self.free),
            'noise_deg': _clean(self.noise_deg),
        }
        if self.uncertainty:
            out['uncertainty'] = {k: _clean(v) for k, v in self.uncertainty.items()}
        cups = {k: {'axis': [_clean(x) for x in c.axis], 'tilt_deg': _clean(c.tilt_deg)}
                for k, c in self.cups.items() if c.axis is not None}
        if cups:
            out['cups'] = cups
        if self.description:
            out['description'] = self.description
        return out

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_yaml())


def all_param_names(joint_names: list[str]) -> list[str]:
    names = [f'{j}.{f}' for j in joint_names for f in JOINT_FIELDS]
    names += ['tool.x', 'tool.y', 'tool.z', 'pivot.x', 'pivot.y', 'pivot.z', 'bar_length']
    return names


def _clean(x: float) -> float:
    """A float for YAML: plain Python float, rounded to 1e-9 so files stay readable."""
    return float(round(float(x), 9))


# ----- loading and validation -----------------------------------------------------------
def load_model(path: str | Path) -> Model:
    data = read_yaml(path, 'model file', ModelError)
    if isinstance(data, dict) and 'rvcal_result' in data and 'model' in data:
        data = data['model']          # a result file is loadable as its calibrated model
    return model_from_dict(data, source=str(path))


def model_from_yaml(text: str, source: str = '<yaml>') -> Model:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        raise ModelError(f'{source}: not valid YAML') from None
    return model_from_dict(data, source)


def _num(value, key: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f'{source}: {key} must be a number, got {value!r}')
    x = float(value)
    if not math.isfinite(x):
        raise ModelError(f'{source}: {key} must be finite, got {value!r}')
    return x


def _xyz(value, key: str, source: str) -> list[float]:
    if not isinstance(value, dict):
        raise ModelError(f'{source}: {key} must be a mapping with x, y, z')
    unknown = set(value) - {'x', 'y', 'z'}
    if unknown:
        raise ModelError(f'{source}: unknown key {key}.{sorted(unknown)[0]}')
    return [_num(value.get(c, 0.0), f'{key}.{c}', source) for c in 'xyz']


def model_from_dict(data, source: str = '<model>') -> Model:
    if not isinstance(data, dict):
        raise ModelError(f'{source}: a model file must be a YAML mapping')
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ModelError(f'{source}: unknown key {sorted(unknown)[0]!r}')
    if data.get('rvcal_model') != 1:
        raise ModelError(f'{source}: missing or unsupported rvcal_model version '
                         f'(expected rvcal_model: 1)')
    conv = data.get('convention', 'mdh')
    if conv not in CONVENTIONS:
        raise ModelError(f'{source}: convention must be one of {CONVENTIONS}, got {conv!r}')
    joints = data.get('joints')
    if not isinstance(joints, list) or not joints:
        raise ModelError(f'{source}: joints must be a non-empty list')
    names, table, limits = [], [], []
    for i, j in enumerate(joints):
        if not isinstance(j, dict):
            raise ModelError(f'{source}: joints[{i}] must be a mapping')
        bad = set(j) - _JOINT_KEYS
        if bad:
            raise ModelError(f'{source}: unknown key joints[{i}].{sorted(bad)[0]}')
        jn = j.get('name')
        if not isinstance(jn, str) or not jn or '.' in jn:
            raise ModelError(f'{source}: joints[{i}].name must be a non-empty string '
                             f'without dots')
        if jn in names:
            raise ModelError(f'{source}: joint name {jn!r} appears twice')
        names.append(jn)
        table.append([_num(j.get(f, 0.0), f'{jn}.{f}', source) for f in JOINT_FIELDS])
        lim = j.get('limits', [-180.0, 180.0])
        if not isinstance(lim, (list, tuple)) or len(lim) != 2:
            raise ModelError(f'{source}: {jn}.limits must be [min, max] in degrees')
        lo, hi = (_num(x, f'{jn}.limits', source) for x in lim)
        if not lo < hi:
            raise ModelError(f'{source}: {jn}.limits must have min < max')
        limits.append([lo, hi])
    tool = _xyz(data.get('tool', {}), 'tool', source)
    if 'pivot' not in data:
        raise ModelError(f'{source}: missing key pivot')
    pivot = _xyz(data['pivot'], 'pivot', source)
    if 'bar_length' not in data:
        raise ModelError(f'{source}: missing key bar_length')
    bar = _num(data['bar_length'], 'bar_length', source)
    if bar <= 0:
        raise ModelError(f'{source}: bar_length must be positive')
    vector = np.array([x for row in table for x in row] + tool + pivot + [bar])
    pnames = all_param_names(names)
    free = data.get('free', [])
    if not isinstance(free, list) or not all(isinstance(f, str) for f in free):
        raise ModelError(f'{source}: free must be a list of parameter names')
    for f in free:
        if f not in pnames:
            raise ModelError(f'{source}: unknown parameter name in free: {f!r}')
    if len(set(free)) != len(free):
        raise ModelError(f'{source}: free lists a parameter twice')
    unc = data.get('uncertainty', {}) or {}
    if not isinstance(unc, dict):
        raise ModelError(f'{source}: uncertainty must be a mapping name: 1-sigma')
    uncertainty = {}
    for k, v in unc.items():
        if k not in pnames:
            raise ModelError(f'{source}: unknown parameter name in uncertainty: {k!r}')
        x = _num(v, f'uncertainty.{k}', source)
        if x < 0:
            raise ModelError(f'{source}: uncertainty.{k} must not be negative')
        uncertainty[k] = x
    noise = _num(data.get('noise_deg', DEFAULT_NOISE_DEG), 'noise_deg', source)
    if noise <= 0:
        raise ModelError(f'{source}: noise_deg must be positive')
    cups = {}
    for k, c in (data.get('cups') or {}).items():
        if k not in ('tool', 'pivot'):
            raise ModelError(f'{source}: unknown key cups.{k} (expected tool or pivot)')
        if not isinstance(c, dict) or set(c) - _CUP_KEYS:
            raise ModelError(f'{source}: cups.{k} takes axis: [x, y, z] and tilt_deg')
        axis = c.get('axis')
        if not isinstance(axis, (list, tuple)) or len(axis) != 3:
            raise ModelError(f'{source}: cups.{k}.axis must be [x, y, z]')
        ax = np.array([_num(x, f'cups.{k}.axis', source) for x in axis])
        if np.linalg.norm(ax) == 0:
            raise ModelError(f'{source}: cups.{k}.axis must not be zero')
        tilt = _num(c.get('tilt_deg', DEFAULT_CUP_TILT_DEG), f'cups.{k}.tilt_deg', source)
        if not 0 < tilt <= 180:
            raise ModelError(f'{source}: cups.{k}.tilt_deg must be in (0, 180]')
        cups[k] = Cup(ax / np.linalg.norm(ax), tilt)
    name = data.get('name', Path(source).stem)
    if not isinstance(name, str):
        raise ModelError(f'{source}: name must be a string')
    desc = data.get('description', '')
    return Model(name=name, convention=conv, joint_names=names, vector=vector,
                 limits_deg=np.array(limits), free=list(free), uncertainty=uncertainty,
                 noise_deg=noise, cups=cups, description=str(desc))
