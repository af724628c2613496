"""
The parameter layout: every quantity a model can calibrate, named, in one vector.

A :class:`Layout` is built once per model from its file and is what every module asks:
the name of each entry, its unit kind (angle in degrees, length in millimetres), where
it lives (which joint, the tool, which setup's pivot, which bar) and its default prior.
Conventions (dh, mdh, urdf) and placements (one pivot, or several setups) are data in
the layout, not index arithmetic in the modules that use it.

More in docs/modules.md, ``rvcal_ros/model/layout.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from ..errors import LayoutError

ANGLE, LENGTH, COMPLIANCE = 'angle', 'length', 'compliance'
COMPLIANCE_MM = 'compliance_mm'    # a prismatic joint's compliance: mm of travel per N
BENDING = 'bending'         # a column's bending: deg of tilt per (m of length x m of reach)
DEG = math.pi / 180.0

# fields of a joint by convention, in the order they are stored
DH_FIELDS = ('theta_offset', 'd', 'a', 'alpha', 'beta')
URDF_ORIGIN_FIELDS = ('x', 'y', 'z', 'roll', 'pitch', 'yaw')
ANGLE_FIELDS = frozenset({'theta_offset', 'alpha', 'beta', 'roll', 'pitch', 'yaw'})
XYZ = ('x', 'y', 'z')
ANGLE_XYZ = ('roll', 'pitch', 'yaw')      # an orientation (deg, URDF: Rz(yaw) Ry(pitch) Rx(roll))
FRAME_FIELDS = URDF_ORIGIN_FIELDS       # a sensor frame: x, y, z (mm), roll, pitch, yaw (deg)
# default prior 1-sigma of a parameter the model's `uncertainty` does not mention: a bar
# is a measured length, the scale reference of the whole calibration; the rest unknown
BAR_PRIOR_MM = 0.01
# default MAP priors (1-sigma, file units) of a URDF chain, the TIAGo findings (issue 12):
# origins of joints 1 mm and 0.5 deg, encoder zeros 5 deg (10 mm prismatic), the tool point
# (a marker, a ball holder: often only roughly known) 50 mm
URDF_MAP_PRIOR = {'x': 1.0, 'y': 1.0, 'z': 1.0, 'roll': 0.5, 'pitch': 0.5, 'yaw': 0.5,
                  'theta_offset': 5.0, 'offset': 10.0}
URDF_TOOL_MAP_PRIOR_MM = 50.0
# default MAP prior of a joint's compliance under gravity (deg/(N m)): an arm joint's is
# rarely above 0.1 rad/(N m); the TIAGo's wrist, whose free play it takes up, ~0.035
COMPLIANCE_MAP_PRIOR = 5.0
# ... and a prismatic joint's (mm/N): a lifting column's few tenths of a mm under 1 kN
COMPLIANCE_MM_MAP_PRIOR = 0.01
UNITS = {ANGLE: 'deg', LENGTH: 'mm', COMPLIANCE: 'deg/Nm', BENDING: 'deg/m2',
         COMPLIANCE_MM: 'mm/N'}


@dataclass(frozen=True)
class Param:
    """One entry of the parameter vector."""

    name: str            # as in files: 'J2.a', 'tool.z', 'B.pivot.x', 'bar.short'
    kind: str            # ANGLE (deg), LENGTH (mm) or COMPLIANCE (deg/(N m))
    group: str           # 'joint' | 'tool' | 'pivot' | 'bar' | 'length0' | 'frame' |
    #                      'compliance'
    owner: str           # joint name, 'tool', setup name ('' alone), bar name ('' alone),
    #                      'frame'
    field: str           # 'theta_offset', 'a', 'x', 'roll', 'offset', 'length', ...
    prior: float | None = None     # default prior 1-sigma (file units), None: unknown
    map_prior: float | None = None  # default MAP prior 1-sigma (file units), None: none

    @property
    def is_angle(self) -> bool:
        return self.kind == ANGLE

    @property
    def unit(self) -> str:
        return UNITS[self.kind]


@dataclass(frozen=True)
class SetupSlots:
    """Where one placement's pivot and bar (or a station's pivot and length0) live."""

    name: str                    # '' for a single-placement model
    pivot: np.ndarray            # (3,) indices of x, y, z
    bar: int                     # index of its bar length; -1: none (a station)
    bar_name: str                # '' for a single-placement model
    length0: int = -1            # index of a station's length at zero reading; -1: none


class Layout:
    """The ordered parameters of a model and the questions every module asks of them."""

    def __init__(self, params: Sequence[Param], setups: Sequence[SetupSlots]):
        self.params = tuple(params)
        self._index = {p.name: i for i, p in enumerate(self.params)}
        if len(self._index) != len(self.params):
            seen = set()
            dup = next(p.name for p in self.params if p.name in seen or seen.add(p.name))
            raise LayoutError(f'parameter name {dup!r} appears twice')
        self.names = [p.name for p in self.params]
        self.is_angle = np.array([p.is_angle for p in self.params], dtype=bool)
        # file units -> rad, mm, rad/(N m)
        self.unit_scale = np.where([p.kind not in (LENGTH, COMPLIANCE_MM)
                                    for p in self.params], DEG, 1.0)
        self.setups = tuple(setups)
        self.tool = np.array([self._index[f'tool.{c}'] for c in XYZ])
        # the tool's orientation on the tip (3,) roll, pitch, yaw; () for a tool point
        self.tool_rpy = np.array([self._index[f'tool.{c}'] for c in ANGLE_XYZ]
                                 if 'tool.roll' in self._index else [], dtype=int)
        self.pivots = np.array([s.pivot for s in self.setups], dtype=int).reshape(-1, 3)
        self.bars = np.array([s.bar for s in self.setups], dtype=int)        # (S,)
        self.length0s = np.array([s.length0 for s in self.setups], dtype=int)  # (S,)
        # a point instrument's sensor frame (6,) x, y, z, roll, pitch, yaw; () without
        self.frame = np.array([self._index[f'frame.{c}'] for c in FRAME_FIELDS]
                              if 'frame.x' in self._index else [], dtype=int)
        # compliance slots, by joint name
        self.compliance = {p.owner: i for i, p in enumerate(self.params)
                           if p.group == 'compliance'
                           and p.kind in (COMPLIANCE, COMPLIANCE_MM)}

    def __len__(self) -> int:
        return len(self.params)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __iter__(self):
        return iter(self.params)

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise LayoutError(f'unknown parameter name {name!r}') from None

    def indices(self, names: Iterable[str]) -> np.ndarray:
        return np.array([self.index(n) for n in names], dtype=int)

    def param(self, name: str) -> Param:
        return self.params[self.index(name)]

    def kind_of(self, name: str) -> str:
        return self.param(name).kind

    def prior(self, name: str, uncertainty: dict | None = None) -> float | None:
        """Return the model's stated 1-sigma of `name`, else its default prior, else None."""
        if uncertainty and name in uncertainty:
            return float(uncertainty[name])
        return self.param(name).prior

    def map_prior(self, name: str, uncertainty: dict | None = None) -> float | None:
        """
        Return the 1-sigma of the MAP prior on `name`, or None for no prior.

        The model's stated uncertainty, else the layout's default MAP prior; a stated 0 (or
        nothing known) is no prior.
        """
        s = (float(uncertainty[name]) if uncertainty and name in uncertainty
             else self.param(name).map_prior)
        return s if s is not None and s > 0 else None

    def setup_index(self, name: str) -> int:
        for k, s in enumerate(self.setups):
            if s.name == name:
                return k
        known = ', '.join(repr(s.name) for s in self.setups)
        raise LayoutError(f'unknown setup {name!r} (the model has {known})')


# ----- building ---------------------------------------------------------------------------
def joint_params(joint: str, fields: Sequence[str], map_priors: dict | None = None
                 ) -> list[Param]:
    """
    Parameters of one chain joint; ``offset`` (prismatic encoder zero) is a length.

    ``map_priors``: default MAP prior 1-sigma by field (a URDF chain's), or None.
    """
    mp = map_priors or {}
    return [Param(f'{joint}.{f}', ANGLE if f in ANGLE_FIELDS else LENGTH, 'joint', joint, f,
                  map_prior=mp.get(f)) for f in fields]


def compliance_params(joints: Sequence[str], prismatic=()) -> list[Param]:
    """Return the joints' compliance parameters (deg/(N m); mm/N prismatic; weak MAP priors)."""
    return [Param(f'{j}.compliance', COMPLIANCE_MM, 'compliance', j, 'compliance',
                  map_prior=COMPLIANCE_MM_MAP_PRIOR) if j in prismatic else
            Param(f'{j}.compliance', COMPLIANCE, 'compliance', j, 'compliance',
                  map_prior=COMPLIANCE_MAP_PRIOR) for j in joints]


def placement_params(setups: Sequence[tuple[str, str]], bar_names: Sequence[str]
                     ) -> tuple[list[Param], list[tuple[str, list[str], str]]]:
    """
    Pivot and bar parameters of the placements.

    ``setups``: (setup name, bar name) pairs; a single placement is ``[('', '')]`` with
    ``bar_names == ['']`` and gives ``pivot.x|y|z`` and ``bar_length``.
    Returns the params and, per setup, (name, its pivot param names, its bar param name).
    """
    params: list[Param] = []
    slots = []
    bar_param = {b: 'bar_length' if b == '' else f'bar.{b}' for b in bar_names}
    for s, b in setups:
        prefix = 'pivot' if s == '' else f'{s}.pivot'
        names = [f'{prefix}.{c}' for c in XYZ]
        params += [Param(n, LENGTH, 'pivot', s, c) for n, c in zip(names, XYZ)]
        slots.append((s, names, bar_param[b]))
    params += [Param(bar_param[b], LENGTH, 'bar', b, 'length', BAR_PRIOR_MM)
               for b in bar_names]
    return params, slots


def station_params(stations: Sequence[str]
                   ) -> tuple[list[Param], list[tuple[str, list[str], str]]]:
    """
    Pivot and length-at-zero-reading parameters of a distance instrument's stations.

    ``stations``: setup names; one station alone is ``['']`` and gives ``pivot.x|y|z``
    and ``length0``. Returns the params and, per station, (name, its pivot param names,
    its length0 param name). A length0 has no default prior: held unless the instrument
    is relative (a telescoping bar, an interferometer), and then unknown.
    """
    params: list[Param] = []
    slots = []
    for s in stations:
        prefix = 'pivot' if s == '' else f'{s}.pivot'
        names = [f'{prefix}.{c}' for c in XYZ]
        params += [Param(n, LENGTH, 'pivot', s, c) for n, c in zip(names, XYZ)]
        l0 = 'length0' if s == '' else f'{s}.length0'
        params.append(Param(l0, LENGTH, 'length0', s, 'length0'))
        slots.append((s, names, l0))
    return params, slots


def frame_params() -> list[Param]:
    """Return the six parameters of a point instrument's sensor frame (no default prior)."""
    return [Param(f'frame.{f}', ANGLE if f in ANGLE_FIELDS else LENGTH, 'frame', 'frame', f)
            for f in FRAME_FIELDS]


def build_layout(chain_params: list[Param], setups: Sequence[tuple[str, str]],
                 bar_names: Sequence[str], slots: str = 'bars',
                 tool_map_prior: float | None = None,
                 compliance: Sequence[Param] = (), tool_rpy: bool = False) -> Layout:
    """
    Lay out chain parameters, then tool, then the instrument's (the order files are written in).

    ``compliance``: the joints' compliance parameters, laid out after the chain's;
    ``tool_map_prior``: the tool point's default MAP prior (mm), or None; ``tool_rpy``:
    the tool has an orientation too (``tool.roll|pitch|yaw``, deg: an instrument that
    measures the tool's orientation).

    ``slots``: what the instrument has. 'bars': a pivot per setup and the bars
    (``setups`` as (setup name, bar name) pairs); 'stations': a pivot and a length0 per
    setup (``setups``' bar names are ignored, ``bar_names`` empty); 'frame': the sensor
    frame (no setups but the one unnamed, ``('', '')``).
    """
    tool = [Param(f'tool.{c}', LENGTH, 'tool', 'tool', c, map_prior=tool_map_prior)
            for c in XYZ]
    if tool_rpy:
        tool += [Param(f'tool.{c}', ANGLE, 'tool', 'tool', c) for c in ANGLE_XYZ]
    if slots == 'bars':
        placement, where = placement_params(setups, bar_names)
    elif slots == 'stations':
        placement, where = station_params([s for s, _ in setups])
    elif slots == 'frame':
        placement, where = frame_params(), []
    else:
        raise ValueError(f'unknown instrument slots {slots!r}')
    params = list(chain_params) + list(compliance) + tool + placement
    index = {p.name: i for i, p in enumerate(params)}
    if slots == 'bars':
        setup_slots = [SetupSlots(s, np.array([index[n] for n in piv]), index[bar],
                                  bar.partition('.')[2] if bar != 'bar_length' else '')
                       for s, piv, bar in where]
    elif slots == 'stations':
        setup_slots = [SetupSlots(s, np.array([index[n] for n in piv]), -1, '', index[l0])
                       for s, piv, l0 in where]
    else:
        setup_slots = [SetupSlots('', np.zeros(0, dtype=int), -1, '')]
    return Layout(params, setup_slots)
