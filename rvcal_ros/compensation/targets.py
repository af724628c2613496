"""
Target files for ``rvcal compensate``: joint targets in, corrected targets out.

More in docs/modules.md, ``rvcal_ros/compensation/targets.py``.
"""
from __future__ import annotations

import csv
import difflib
import io
import math
from pathlib import Path

import numpy as np

from ..geometry import matrix_to_rpy_rad
from ..model import Model
from ..poses.table import read_columns
from ..yamlfile import dump_yaml, read_yaml
from .solve import Compensation
from ..errors import CompensationError

YAML_SUFFIXES = ('.yaml', '.yml')
NAME_COLUMN = 'name'


def file_kind(path: str | Path, what: str) -> str:
    """Return 'yaml' or 'csv' by the file's extension; refuse any other."""
    suffix = Path(path).suffix.lower()
    if suffix in YAML_SUFFIXES:
        return 'yaml'
    if suffix == '.csv':
        return 'csv'
    raise CompensationError(f'{what} {path}: must end in .yaml, .yml or .csv')


def _near(name: str, names) -> str:
    near = difflib.get_close_matches(name.strip(), list(names), n=1, cutoff=0.5)
    return f' (did you mean {near[0]!r}?)' if near else ''


def read_targets(path: str | Path, model: Model) -> tuple[list[str], np.ndarray, list[str]]:
    """
    Return (names, q (N, J) in q units, ignored CSV columns) of a target file.

    Every target must give every joint of the model, as a finite number.
    """
    kind = file_kind(path, '--targets')
    p = Path(path)
    if not p.is_file():
        raise CompensationError(f'target file not found: {p}' if not p.exists() else
                                f'target file {p} is not a file')
    if kind == 'yaml':
        return (*_read_yaml(p, model), [])
    return _read_csv(p, model)


def _read_yaml(path: Path, model: Model) -> tuple[list[str], np.ndarray]:
    data = read_yaml(path, 'target file', CompensationError)
    if isinstance(data, dict):
        key = next((k for k in ('targets', 'poses') if k in data), None)
        if key is None:
            raise CompensationError(f'{path}: expected a list of joint: degrees maps (or '
                                    f'one under targets:)')
        data = data[key]
    if not isinstance(data, list) or not data:
        raise CompensationError(f'{path}: expected a non-empty list of joint: degrees maps')
    joints = model.joint_names
    names, rows = [], []
    for i, entry in enumerate(data):
        if not isinstance(entry, dict):
            raise CompensationError(f'{path}: target {i} is not a map of joint: degrees')
        label = entry.get(NAME_COLUMN, i)
        if not isinstance(label, (str, int)) or isinstance(label, bool):
            raise CompensationError(f'{path}: target {i}: name must be text')
        extra = [k for k in entry if k != NAME_COLUMN and k not in joints]
        if extra:
            raise CompensationError(f'{path}: target {label} names joint {extra[0]!r}, which '
                                    f'model {model.name!r} does not have'
                                    f'{_near(str(extra[0]), joints)}')
        row = []
        for j in joints:
            if j not in entry:
                raise CompensationError(f'{path}: target {label} lacks joint {j!r}')
            v = entry[j]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise CompensationError(f'{path}: target {label} {j} must be a number '
                                        f'(deg; mm for a prismatic joint), got {v!r}')
            row.append(float(v))
        names.append(str(label))
        rows.append(row)
    return names, np.array(rows) / model.q_to_file


def _read_csv(path: Path, model: Model) -> tuple[list[str], np.ndarray, list[str]]:
    """Read a CSV target file with the pose tables' reader (the same units and refusals)."""
    try:
        text = path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError:
        raise CompensationError(f'{path}: not a text (UTF-8) CSV file') from None
    joints = model.joint_names
    cols = read_columns(text, str(path), joints, [f'model joint {j!r}' for j in joints],
                        ['m' if p else 'rad' for p in model.prismatic], optional=(NAME_COLUMN,),
                        row='target', error=CompensationError)
    labels = cols.optional[0]
    names = labels if labels is not None else [str(i) for i in range(len(cols.data))]
    return names, cols.data, cols.ignored


def _r(x: float, digits: int = 9) -> float:
    return float(round(float(x), digits)) + 0.0


def corrected_yaml(model: Model, comp: Compensation, names, source: str = '',
                   tcp=None) -> str:
    """Return the YAML of the corrected targets (mm, deg)."""
    to_file = model.q_to_file
    targets = []
    for i, name in enumerate(names):
        rpy = np.degrees(matrix_to_rpy_rad(comp.cartesian_R[i]))
        targets.append({
            'name': name,
            'joints': {j: _r(v) for j, v in zip(model.joint_names, comp.q_target[i] * to_file)},
            'corrected': {j: _r(v) for j, v in zip(model.joint_names, comp.q[i] * to_file)},
            'cartesian': {**{c: _r(v, 6) for c, v in zip('xyz', comp.cartesian_mm[i])},
                          **{c: _r(v, 9) for c, v in zip(('roll', 'pitch', 'yaw'), rpy)}},
            'error_mm': {'nominal': _r(comp.nominal_error_mm[i], 6),
                         'compensated': _r(comp.error_mm[i], 9)},
            'orientation_error_deg': _r(comp.orientation_error_deg[i], 9)})
    out = {'rvcal_compensation': 1, 'result': source, 'model': model.name,
           'tcp': ('ball centre' if tcp is None else
                   {c: _r(v, 6) for c, v in zip('xyz', tcp)}),
           'orientation': ('matched' if comp.orientation else
                           'position first; orientation as far as the joints allow'),
           'summary': _summary(comp), 'targets': targets}
    return dump_yaml(out, sort_keys=False, default_flow_style=None, width=100)


def corrected_csv(model: Model, comp: Compensation, names) -> str:
    """Return the CSV of the corrected targets (rad, m)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow([NAME_COLUMN, *model.joint_names, 'x', 'y', 'z', 'roll', 'pitch', 'yaw',
                'nominal_error_mm', 'error_mm', 'orientation_error_deg'])
    for i, name in enumerate(names):
        rpy = matrix_to_rpy_rad(comp.cartesian_R[i])
        w.writerow([name, *(repr(float(v)) for v in comp.q[i]),
                    *(repr(float(v) / 1000.0) for v in comp.cartesian_mm[i]),
                    *(repr(float(v)) for v in rpy),
                    repr(_r(comp.nominal_error_mm[i], 6)), repr(_r(comp.error_mm[i], 9)),
                    repr(_r(comp.orientation_error_deg[i], 9))])
    return buf.getvalue()


def _summary(comp: Compensation) -> dict:
    def stats(x):
        return {'rms': _r(math.sqrt(float(np.mean(x ** 2))), 6), 'max': _r(np.max(x), 6)}
    return {'targets': len(comp.q), 'nominal_error_mm': stats(comp.nominal_error_mm),
            'compensated_error_mm': stats(comp.error_mm)}


def corrected_text(path: str | Path, model: Model, comp: Compensation, names,
                   source: str = '', tcp=None) -> str:
    """Return the corrected targets in the format ``path``'s extension names."""
    if file_kind(path, '--out') == 'yaml':
        return corrected_yaml(model, comp, names, source, tcp)
    return corrected_csv(model, comp, names)
