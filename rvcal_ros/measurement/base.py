"""
The interface every measurement type implements: what the engine asks of an instrument.

More in docs/modules.md, ``rvcal_ros/measurement/base.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..bag.cdr import MeasurementMsg, decode_stamped, encode_stamped
from ..errors import MeasurementError
from ..model import InstrumentKeys
from ..model.kinematics import forward

M_TO_MM = 1000.0            # ROS messages are in metres, the model in mm


@dataclass
class Rows:
    """The rows of N poses: k residuals each, and their Jacobians."""

    r: np.ndarray                   # (N, k) mm
    dr_dp: np.ndarray | None        # (N, k, P) per file unit (columns not asked: zero)
    dr_dq: np.ndarray | None        # (N, k, J) mm per q unit
    E: np.ndarray                   # (N, 3) ball centre / measured point, base frame


def setup_index(model, n: int, setup=None) -> np.ndarray:
    """(n,) setup of each pose: None means the first (single-placement models)."""
    if setup is None:
        return np.zeros(n, dtype=int)
    s = np.asarray(setup, dtype=int).reshape(-1)
    if len(s) != n:
        raise ValueError(f'{len(s)} setup indices for {n} poses')
    return s


def pair_distance_rows(model, q: np.ndarray, idx: np.ndarray,
                       vector: np.ndarray | None = None):
    """
    Return the gradient of the distance between the points E of every pair of poses.

    a_ij (pairs, P) over the columns ``idx`` with delta d_ij = a_ij . delta p, the
    distances d_ij, and (i, j): the quantity of a ball-bar's and a distance
    instrument's predicted accuracy (ISO 9283's distance accuracy).
    """
    kin = forward(model, q, vector=vector)
    G = kin.jacobian(idx)[:, :, idx]                       # (N, 3, P)
    i, j = np.triu_indices(len(q), 1)
    diff = kin.E[i] - kin.E[j]
    d = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(d, 1e-12)[:, None]
    A = np.einsum('nk,nkp->np', u, G[i] - G[j])
    return A, d, (i, j)


class Measurement:
    """
    One instrument: the rows it gives per pose and everything the engine asks of them.

    Subclasses set the class attributes and implement :meth:`rows` (and, for
    instruments that measure something, :meth:`predict`); the rest has defaults that
    suit an instrument whose measurement any configuration can take (no closed loop).
    """

    name = ''
    k = 1                              # rows per pose
    value_names: tuple = ()            # columns of the measured values; (): none
    quantity = 'distance'              # predicted accuracy: 'distance' | 'position'
    pairs = True                       # the quantity is per pair of poses (else per pose)
    closed_loop = False                # poses must close a loop (the reachable set)
    # its rows see a pose's error only along the line to one placement's fixed pivot: one
    # placement leaves the error across it unseen (the verdict: at best predicted)
    blind_across = False
    min_poses = 1                      # fewer poses than this are refused
    # the model file: its `measurement:` keys, layout slots, whether sigma_mm is needed
    keys = InstrumentKeys(frozenset({'type'}), 'bars', False)
    # the wire: the live message ('' measures nothing), its fields after the header
    # ((struct format, alignment) parts), the default topic, a simulated frame_id
    message_type = ''
    parts: tuple = ()
    default_topic = ''
    sim_frame = 'station'
    # rvcal import: its flags, required and taken (beyond --measure); the numbers of its own
    # (flag, measurement key, help), added to the command by the type
    import_flags: tuple = ()
    import_needs: tuple = ()
    import_options: tuple = ()
    summary = ''                       # what it is, in a few words (the command's help)

    @property
    def accuracy_dims(self) -> int:
        """Return the components of one element of the accuracy quantity (a pair, a pose)."""
        return 1 if self.pairs else self.k

    @property
    def table_scale(self) -> np.ndarray:
        """Return model units per table unit of each value column (m in tables: mm)."""
        return np.full(self.width, M_TO_MM)

    @property
    def width(self) -> int:
        """Return how many measured values a pose has (the table's value columns)."""
        return len(self.value_names)

    # ----- rows ------------------------------------------------------------------------
    def rows(self, model, q: np.ndarray, setup, values: np.ndarray | None,
             vector: np.ndarray, jacobians: bool = True, columns=None) -> Rows:
        """
        Return the residual rows of poses q and their Jacobians.

        ``values`` None: the model's own prediction (every residual zero), for uses
        that need only the Jacobians (design, identifiability).
        """
        raise NotImplementedError

    def predict(self, model, q: np.ndarray, setup=None,
                vector: np.ndarray | None = None) -> np.ndarray | None:
        """Return the values (N, k) the model predicts at poses q; None: it measures nothing."""
        return None

    def check_values(self, model, n: int, values) -> np.ndarray | None:
        """Return the measured values as an (n, k) array, or refuse them in one line."""
        if not self.value_names:
            if values is not None:
                raise MeasurementError(f'a {self.name} measures nothing per pose: no '
                                       f'measured values are taken')
            return None
        what = ', '.join(self.value_names)
        if values is None:
            raise MeasurementError(f'a {self.name} measurement needs its measured values '
                                   f'({what} per pose); none were given')
        v = np.asarray(values, dtype=float)
        if v.ndim == 1 and self.width == 1:
            v = v[:, None]
        if v.shape != (n, self.width):
            raise MeasurementError(f'measured values must be an ({n}, {self.width}) array '
                                   f'({what} per pose), got shape {v.shape}')
        if not np.all(np.isfinite(v)):
            i = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
            raise MeasurementError(f'measured values of pose {i} are NaN or infinite')
        return v

    # ----- noise -----------------------------------------------------------------------
    def sigma_mm(self, model) -> float:
        """Return the instrument's own 1-sigma of one averaged measurement (mm)."""
        return float(model.measurement.sigma_mm)

    # ----- a consistent point, generic poses, a start ----------------------------------
    def consistent(self, model, q: np.ndarray, setup=None, values=None,
                   vector: np.ndarray | None = None):
        """
        Return poses and values at which every residual is zero.

        Default: the poses kept, the values replaced by the model's prediction.
        """
        return np.array(q, dtype=float, copy=True), self.predict(model, q, setup, vector)

    def generic_poses(self, model, n_free: int):
        """
        Return a sound pose set: (q, setup, values) whose rank is the model's generic one.

        Default: 4 x (free + 10) configurations per setup drawn uniformly over the joint
        ranges (fixed seed), measured by the model itself.
        """
        lim = model.q_limits
        rng = np.random.default_rng(20240917)
        n = 4 * (n_free + 10) * model.n_setups
        q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, len(lim)))
        setup = np.arange(n) % model.n_setups
        return q, setup, self.predict(model, q, setup)

    def start(self, model, q: np.ndarray, setup=None, values=None):
        """Return the model to fit from: its own parameters started from the data."""
        return model

    # ----- simulation ------------------------------------------------------------------
    def simulate_values(self, truth, q_true: np.ndarray, setup, rng: np.random.Generator,
                        sigma_mm: float | None = None) -> np.ndarray | None:
        """Return what the instrument measures at the true poses: the truth's values + noise."""
        v = self.predict(truth, q_true, setup)
        if v is None:
            return None
        s = self.sigma_mm(truth) if sigma_mm is None else sigma_mm
        return v + rng.normal(0.0, 1.0, v.shape) * s

    def true_instrument(self, model, truth, rng: np.random.Generator):
        """Return a simulated truth with the instrument's own placement made true as well."""
        return truth

    # ----- predicted accuracy ----------------------------------------------------------
    def accuracy_rows(self, model, q: np.ndarray, names: list[str], setup=None,
                      vector: np.ndarray | None = None):
        """
        Return the gradients of the accuracy quantity: A (M, d, len(names)) and pairs.

        Per element (a pair of poses, or a pose) d components whose predicted 1-sigma
        error is sqrt(sum_d a C a^T); ``pairs`` the (i, j) of each element, or None.
        Default (distance between two poses' points): d = 1 over pairs.
        """
        idx = model.layout.indices(names)
        A, _, ij = pair_distance_rows(model, q, idx, vector)
        return A[:, None, :], ij

    def accuracy_values(self, model, q: np.ndarray, setup=None,
                        vector: np.ndarray | None = None) -> np.ndarray:
        """Return the accuracy quantity (M, d) of poses q under the model (or vector)."""
        E = forward(model, q, jacobians=False, vector=vector).E
        i, j = np.triu_indices(len(q), 1)
        return np.linalg.norm(E[i] - E[j], axis=1)[:, None]

    # ----- identifiability -------------------------------------------------------------
    def label(self, model, direction: dict[str, float]) -> str | None:
        """Name a null direction that involves the instrument's own parameters, or None."""
        return None

    def held_last(self, model, name: str) -> bool:
        """Tell whether a parameter is held only after everything else (an unknown placement)."""
        return False

    # ----- markers ---------------------------------------------------------------------
    def markers(self, model, frame: str, q: np.ndarray | None = None, setup=None,
                values: np.ndarray | None = None) -> list[dict]:
        """Draw the instrument: visualization_msgs/Marker-shaped dicts."""
        return []

    # ----- wire side -------------------------------------------------------------------
    def values_of(self, fields: tuple) -> np.ndarray:
        """Return the values (width,) in model units of a message's fields (default: m)."""
        return np.asarray(fields, dtype=float) * M_TO_MM

    def fields_of(self, v: np.ndarray, like: tuple | None = None) -> tuple:
        """Return a message's fields of values ``v`` (model units); ``like``: a sample's."""
        return tuple(float(x) / M_TO_MM for x in v)

    def read(self, data) -> MeasurementMsg:
        """Decode the CDR bytes of the live message: stamp, frame_id, its fields as sent."""
        return decode_stamped(data, self.message_type, self.parts)

    def decode(self, data) -> MeasurementMsg:
        """Decode the CDR bytes of the live message: stamp, frame_id, values in model units."""
        msg = self.read(data)
        return MeasurementMsg(msg.stamp_ns, msg.frame_id, self.values_of(msg.value))

    def encode(self, stamp_ns: int, v, frame_id: str = '', like: tuple | None = None) -> bytes:
        """Return the CDR bytes of the live message of values ``v`` (model units)."""
        return encode_stamped(stamp_ns, frame_id, self.parts,
                              self.fields_of(np.asarray(v, dtype=float), like))

    def problem(self, v: np.ndarray) -> str:
        """Say why one decoded reading is malformed ('' when it is fine)."""
        return '' if np.all(np.isfinite(v)) else 'a non-finite value'

    def mean(self, v: np.ndarray) -> np.ndarray:
        """Return what a still window of readings (n, width) averages to."""
        return np.asarray(v, dtype=float).mean(axis=0)

    def motion(self, v: np.ndarray) -> tuple[float, float]:
        """
        Return (spread, drift) of readings ``v`` (n, width), in mm.

        Spread: the RMS distance of the readings from their mean (jitter); drift: the
        distance between the means of the first and second halves (a step, a drift).
        """
        v = np.asarray(v, dtype=float).reshape(len(v), -1)
        spread = float(np.sqrt(np.mean(np.sum((v - v.mean(axis=0)) ** 2, axis=1))))
        m = len(v) // 2
        drift = float(np.linalg.norm(v[:m].mean(axis=0) - v[m:].mean(axis=0))) if m else 0.0
        return spread, drift

    def sample_noise(self, model, v: np.ndarray, rng: np.random.Generator, sigma_mm: float,
                     uniform: bool = False) -> np.ndarray:
        """
        Return readings ``v`` (n, width) with one sample's instrument noise added.

        N(0, sigma_mm) per component; ``uniform``: a uniform draw of up to sigma_mm instead
        (a simulated jitter).
        """
        shape = np.shape(v)
        if uniform:
            return v + rng.uniform(-sigma_mm, sigma_mm, shape)
        return v + rng.normal(0.0, sigma_mm, shape)

    def import_model(self, d: dict, given: dict, sigma_mm: float) -> None:
        """
        Make a URDF import's model dict (``d``, a fixed ball-bar's) this type's.

        ``given``: the import flags' values (None: not given), by flag; ``sigma_mm`` the
        instrument's 1-sigma (the flag's or the default). Default: an instrument that
        measures (no bar, a ``measurement:`` mapping with its sigma, topic and options).
        """
        if not self.value_names:
            return
        d.pop('bar_length')
        d.pop('uncertainty')
        spec = {'type': self.name, 'sigma_mm': float(sigma_mm)}
        if given.get('--topic-measure'):
            spec['topic'] = given['--topic-measure']
        for flag, key, _ in self.import_options:
            if given.get(flag) is not None:
                spec[key] = float(given[flag])
        d['measurement'] = spec
