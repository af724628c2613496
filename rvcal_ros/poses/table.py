"""
Pose tables: a session as a CSV file, one row per pose.

More in docs/modules.md, ``rvcal_ros/poses/table.py``.
"""
from __future__ import annotations

import csv
import difflib
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import TableError
from ..measurement import measurement_of
from ..model import Model

# a joint value further outside the model's limits than this share of the joint's range
# is refused (a unit mix-up), a nearer one used and counted
LIMIT_SLACK = 0.10
SETUP_COLUMN = 'setup'
ROLE_COLUMN = 'role'
ROLES = ('calibrate', 'verify', 'register')
# a backlash by approach direction (``backlash: {sign: approach}``): the direction each
# joint last moved into the pose, column approach.<joint>
APPROACH_PREFIX = 'approach.'
APPROACH_WORDS = {'+1': 1.0, '1': 1.0, '-1': -1.0, '0': 0.0, '': 0.0}


def is_table(path) -> bool:
    """Tell whether a session argument names a pose table (a .csv file)."""
    return str(path).lower().endswith('.csv')


def value_columns(model: Model) -> tuple[str, ...]:
    """Return the table's column names of the model's measured values (its type's)."""
    return tuple(measurement_of(model).value_names)


def parse_columns(text: str | None) -> dict[str, str]:
    """
    Read ``--columns NAME=COLUMN,...``: the model's name, the table's column that holds it.

    Refused in one line: an entry without ``=``, an empty name, a name given twice.
    """
    out: dict[str, str] = {}
    if not text:
        return out
    for entry in text.split(','):
        name, eq, col = (s.strip() for s in entry.partition('='))
        if not eq or not name or not col:
            raise TableError(f'--columns: {entry.strip()!r} is not NAME=COLUMN (e.g. '
                             'x=x1,y=y1,z=z1)')
        if name in out:
            raise TableError(f'--columns names {name!r} twice')
        out[name] = col
    return out


@dataclass
class Table:
    """The poses of a table, in file order."""

    path: str
    q: np.ndarray                        # (N, J) rad / m, model joint order
    values: np.ndarray | None            # (N, k) mm, or None (a fixed ball-bar)
    setups: list[str] | None             # per pose, or None (no setup column)
    roles: list[str] | None = None       # per pose (calibrate | verify), or None (no role
    #                                      column)
    ignored: list[str] = field(default_factory=list)    # columns not read
    beyond: dict = field(default_factory=dict)   # joint -> (count, furthest value, q units)
    approach: np.ndarray | None = None   # (N, J) +1/-1/0: ``approach.<joint>`` columns (a
    #                                      model whose backlash has sign: approach), or None

    def limits_line(self, model: Model) -> str | None:
        """Return the one line on joint values outside the model's limits, or None."""
        if not self.beyond:
            return None
        parts = []
        for j, (n, far) in self.beyond.items():
            k = model.joint_names.index(j)
            lo, hi = model.q_limits[k]
            unit = 'm' if model.prismatic[k] else 'rad'
            parts.append(f'{n} of {j} (limits [{lo:.4g}, {hi:.4g}] {unit}, furthest '
                         f'{far:.4g})')
        n = sum(c for c, _ in self.beyond.values())
        return (f'{self.path}: {n} joint value{"s" if n != 1 else ""} outside the model\'s '
                f'limits, used: {", ".join(parts)}')


def read_table(path, model: Model, columns: dict[str, str] | None = None,
               any_role: bool = False) -> Table:
    """Read a pose table for ``model`` (see docs/modules.md; ``any_role``: as parse_table)."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError:
        raise TableError(f'{path}: not a text (UTF-8) CSV file') from None
    return parse_table(text, model, columns, str(path), any_role)


def parse_table(text: str, model: Model, columns: dict[str, str] | None = None,
                source: str = '<table>', any_role: bool = False) -> Table:
    """
    Read a pose table's text for ``model`` (see docs/modules.md).

    ``any_role``: a role word other than calibrate or verify is kept (``rvcal verify
    --register role=stationing`` names rows by it) instead of refused.
    """
    columns = dict(columns or {})
    vcols = value_columns(model)
    wanted = list(model.joint_names) + list(vcols)
    known = wanted + [SETUP_COLUMN, ROLE_COLUMN]
    for name in columns:
        if name not in known:
            raise TableError(f'--columns: {name!r} is not a column of model {model.name!r} '
                             f'(its joints, {", ".join(vcols) + ", " if vcols else ""}'
                             f'{SETUP_COLUMN}, {ROLE_COLUMN})')
    read_as: dict[str, str] = {}         # table column -> the model's name read from it
    for name in known:
        col = columns.get(name, name)
        if col in read_as:
            first = read_as[col]
            raise TableError(f'--columns: the table\'s column {col!r} would be read as both '
                             f'{first} and {name}: map each name to its own column')
        read_as.setdefault(col, name)
    kinds = [('model joint ' if n in model.joint_names else
              f'{measurement_of(model).name} measurement column ') + repr(n) for n in wanted]
    units = [('m' if model.prismatic[model.joint_names.index(n)] else 'rad')
             if n in model.joint_names else 'm' for n in wanted]
    comp = model.compliance
    ways = [f'{APPROACH_PREFIX}{n}' for n in model.joint_names] if (
        comp is not None and comp.backlash and comp.sign == 'approach') else []
    cols = read_columns(text, source, [columns.get(n, n) for n in wanted], kinds, units,
                        optional=(columns.get(SETUP_COLUMN, SETUP_COLUMN),
                                  columns.get(ROLE_COLUMN, ROLE_COLUMN), *ways),
                        option=None if columns else '--columns')
    data, lines = cols.data, cols.lines
    setups = cols.optional[0]
    roles = _roles(cols.optional[1], columns.get(ROLE_COLUMN, ROLE_COLUMN), source, lines,
                   any_role)
    ignored = cols.ignored
    J = model.n_joints
    q = data[:, :J]
    beyond = _check_limits(model, q, [columns.get(n, n) for n in model.joint_names], source,
                           lines)
    values = data[:, J:] * measurement_of(model).table_scale if vcols else None
    if setups is not None and not any(setups):
        setups = None
    approach = _approach(cols.optional[2:], ways, source, cols.lines, len(q))
    return Table(source, q, values, setups, roles, ignored, beyond, approach)


def _approach(cells: list, names: list[str], source: str, lines: list[int],
              n: int) -> np.ndarray | None:
    """
    Return the ``approach.<joint>`` columns (n, J) as +1/-1/0, or None (none given).

    A joint without its column: 0 (not known, no shift). A cell other than +1, 1, -1,
    0 or empty (0) is refused.
    """
    if not any(c is not None for c in cells):
        return None
    out = np.zeros((n, len(names)))
    for j, (col, name) in enumerate(zip(cells, names)):
        for i, cell in enumerate(col or ()):
            word = cell.strip()
            if word not in APPROACH_WORDS:
                raise TableError(f'{source}: line {lines[i + 1]} (pose {i}), column {name!r}: '
                                 f'{cell!r} is not a direction (+1, -1 or 0)')
            out[i, j] = APPROACH_WORDS[word]
    return out


def _roles(cells, column: str, source: str, lines: list[int],
           any_role: bool = False) -> list[str] | None:
    """Return each pose's role (an empty cell: calibrate); refuse another word."""
    if cells is None:
        return None
    out = []
    for i, cell in enumerate(cells):
        role = cell or 'calibrate'
        if role not in ROLES and not any_role:
            raise TableError(f'{source}: line {lines[i + 1]} (pose {i}), column {column!r}: '
                             f'{cell!r} is not a role (calibrate, verify or register)')
        out.append(role)
    return out


@dataclass
class Columns:
    """The numeric columns of a CSV text, read by :func:`read_columns`."""

    data: np.ndarray                     # (N, k) in the file's units, the order asked
    optional: list                       # per optional column: its cells (N,) or None
    ignored: list[str]                   # header columns not read
    lines: list[int]                     # lines[1 + i]: the file line of row i


def read_columns(text: str, source: str, names: list[str], kinds: list[str],
                 units: list[str], optional=(), row: str = 'pose', option: str | None = None,
                 error=TableError) -> Columns:
    """
    Read the numeric columns ``names`` (and the text columns ``optional``) of a CSV text.

    One reader for pose tables and compensation targets (joint values in JointState
    units, rad; m for a prismatic joint: ``units`` names each column's). A header row,
    then one row per ``row`` (blank lines skipped, a quoted newline counted in the line
    numbers). Refused in one line naming the place, as ``error``: no header, a header
    naming a column twice, a column of ``names`` missing (``kinds`` says what it holds;
    ``option`` names the command-line option that maps other names), a row with another
    number of cells than the header, a cell that is not a finite number, no row.
    """
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise error(f'{source}: not a CSV file ({exc})') from None
    rows = [r for r in rows if any(c.strip() for c in r)]      # blank lines
    if not rows:
        raise error(f'{source}: empty (a header row naming the columns is expected)')
    header = [c.strip() for c in rows[0]]
    seen = set()
    for c in header:
        if c in seen:
            raise error(f'{source}: the header names column {c!r} twice')
        seen.add(c)
    where = {c: i for i, c in enumerate(header)}
    missing = [k for k, n in enumerate(names) if n not in where]
    if missing:
        k = missing[0]
        others = [c for c in header if c not in names]
        near = difflib.get_close_matches(names[k], others, n=1, cutoff=0.5)
        raise error(f'{source}: no column {names[k]!r} for {kinds[k]}'
                    + (f' (nor {len(missing) - 1} more: '
                       f'{", ".join(names[j] for j in missing[1:])})'
                       if len(missing) > 1 else '')
                    + (f' (did you mean {near[0]!r}?)' if near else '')
                    + f'; the columns are {", ".join(header)}'
                    + (f'; {option} NAME=COLUMN maps other names' if option else ''))
    used = set(names) | {c for c in optional if c in where}
    ignored = [c for c in header if c not in used]
    body = rows[1:]
    if not body:
        raise error(f'{source}: no {row} (a header row only)')
    data = np.empty((len(body), len(names)))
    texts = [[] if c in where else None for c in optional]
    lines = _line_numbers(text, len(rows))
    for i, cells in enumerate(body):
        line = lines[i + 1]
        if len(cells) != len(header):
            raise error(f'{source}: line {line} ({row} {i}) has {len(cells)} cells, the '
                        f'header {len(header)}')
        for j, name in enumerate(names):
            cell = cells[where[name]].strip()
            try:
                x = float(cell)
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise error(f'{source}: line {line} ({row} {i}), column {name!r}: {cell!r} '
                            f'is not a finite number ({units[j]})')
            data[i, j] = x
        for c, out in zip(optional, texts):
            if out is not None:
                out.append(cells[where[c]].strip())
    return Columns(data, texts, ignored, lines)


def _line_numbers(text: str, n_rows: int) -> list[int]:
    """Return the 1-based line of each non-blank CSV record (quoted newlines counted)."""
    out, line = [], 1
    for row in csv.reader(io.StringIO(text)):
        if any(c.strip() for c in row):
            out.append(line)
        line += sum(c.count('\n') for c in row) + 1
    return out[:n_rows] + [0] * max(n_rows - len(out), 0)


def _check_limits(model: Model, q: np.ndarray, names: list[str], source: str,
                  lines: list[int]) -> dict:
    """Count joint values outside the limits; refuse one far outside (a unit mix-up)."""
    lim = model.q_limits
    span = lim[:, 1] - lim[:, 0]
    slack = LIMIT_SLACK * np.where(span > 0, span, 1.0)
    below = lim[:, 0] - q
    above = q - lim[:, 1]
    out = np.maximum(below, above)                     # > 0: outside, by that much
    far = np.argwhere(out > slack)
    if len(far):
        i, j = far[0]
        unit = 'm' if model.prismatic[j] else 'rad'
        hint = (' (degrees in a radian column?)' if not model.prismatic[j] else
                ' (mm in a metre column?)')
        raise TableError(f'{source}: line {lines[i + 1]} (pose {i}), column {names[j]!r}: '
                         f'{q[i, j]:.6g} {unit} is far outside joint '
                         f'{model.joint_names[j]}\'s limits [{lim[j, 0]:.4g}, '
                         f'{lim[j, 1]:.4g}] {unit}{hint}')
    beyond = {}
    for j in range(model.n_joints):
        mask = out[:, j] > 0
        if mask.any():
            k = int(np.argmax(np.where(mask, out[:, j], -np.inf)))
            beyond[model.joint_names[j]] = (int(mask.sum()), float(q[k, j]))
    return beyond


def table_text(model: Model, q: np.ndarray, values: np.ndarray | None = None,
               setups: list[str] | None = None, roles: list[str] | None = None) -> str:
    """
    Return a pose table's text: joints (rad / m), measured values (m), setup, role.

    ``values`` (N, k) in mm as the engine has them; a ``setup`` column when ``setups``
    names any; a ``role`` column when ``roles`` has a verify capture. Floats are written
    exactly (the shortest text that reads back the same).
    """
    q = np.asarray(q, dtype=float)
    vcols = value_columns(model)
    if vcols and values is None:
        raise TableError(f'a {measurement_of(model).name} table needs the measured values '
                         f'({", ".join(vcols)}); the session has none')
    header = list(model.joint_names) + list(vcols)
    scale = measurement_of(model).table_scale
    with_setup = setups is not None and any(setups)
    if with_setup:
        header.append(SETUP_COLUMN)
    with_role = roles is not None and bool({'verify', 'register'} & set(roles))
    if with_role:
        header.append(ROLE_COLUMN)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(header)
    for i in range(len(q)):
        row = [repr(float(x)) for x in q[i]]
        if vcols:
            row += [repr(float(x)) for x in np.asarray(values[i]) / scale]
        if with_setup:
            row.append(setups[i])
        if with_role:
            row.append(roles[i])
        w.writerow(row)
    return buf.getvalue()


def write_table(path, model: Model, q: np.ndarray, values: np.ndarray | None = None,
                setups: list[str] | None = None, roles: list[str] | None = None) -> None:
    """Write a pose table (see :func:`table_text`); nothing is written on a refusal."""
    text = table_text(model, q, values, setups, roles)
    Path(path).write_text(text)


def table_poses(path, model: Model, columns: dict[str, str] | None = None,
                any_role: bool = False):
    """
    Return a table's poses as a session's (:class:`~rvcal_ros.poses.session.SessionPoses`).

    ``source`` is ``'table'``, ``values`` the measured values (mm), ``setups`` the setup
    column (or None), ``roles`` the role column (or None: every pose calibrates; the
    caller splits the verify rows off, as a session's), ``notes`` the line on joint values
    outside the limits.
    """
    from .session import SessionPoses
    if not Path(path).is_file():
        raise TableError(f'pose table not found: {path}')
    table = read_table(path, model, columns, any_role)
    line = table.limits_line(model)
    return SessionPoses(table.q, 'table', str(path), {}, setups=table.setups,
                        values=table.values, notes=[line] if line else [],
                        ignored=list(table.ignored), roles=table.roles,
                        approach=table.approach), table


def column_cells(path, column: str) -> list[str] | None:
    """Return the text cells of a table's column, one per pose (None: no such column)."""
    text = Path(path).read_text(encoding='utf-8-sig')
    return read_columns(text, str(path), [], [], [], optional=(column,)).optional[0]
