"""
The interface every measurement type implements: what the engine asks of an instrument.

A measurement type is one module of this package (``ballbar.py``, ``distance.py``,
``point.py``) holding one :class:`Measurement` subclass, registered by its ``name`` in
:data:`rvcal_ros.measurement.TYPES`; a model's ``measurement: {type: ...}`` picks it. It
answers, for poses q (N, J) of setups (N,) with measured values (N, k) (none for a fixed
ball-bar):

* its **rows**: k residuals per pose (ballbar 1, distance 1, point 3), their Jacobian
  with respect to the parameters (layout columns, per file unit; optionally only some
  columns) and to the joint values (per q unit): :meth:`Measurement.rows`;
* its **noise**: the instrument's own 1-sigma (``measurement.sigma_mm``); the engine
  whitens each pose by C_i = G_i Sigma_q G_i^T + sigma_m^2 I_k, G_i = dr_i/dq
  (:class:`rvcal_ros.estimation.residual.Weights`);
* its own **parameters**, as slots of the layout (``slots``: 'bars', 'stations' or
  'frame', see :func:`rvcal_ros.model.layout.build_layout`), and which of them are held
  last when the data cannot see them (:meth:`Measurement.held_last`);
* a **consistent point**: poses (and values) for which every residual is zero
  (:meth:`Measurement.consistent`), where identifiability is judged;
* a **start** for its own parameters (:meth:`Measurement.start`);
* how a simulated instrument **measures** (:meth:`Measurement.simulate_values`);
* the **quantity** its predicted accuracy is stated in, gauge-free
  (:meth:`Measurement.accuracy_rows`, :meth:`Measurement.accuracy_values`);
* the **labels** of its null directions (:meth:`Measurement.label`);
* how it is drawn as **markers** (:meth:`Measurement.markers`).

Types are stateless: one instance each, asked with the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MeasurementError
from ..model.kinematics import forward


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
    model_keys = frozenset({'type'})   # keys its `measurement:` mapping takes
    slots = 'bars'                     # its own layout slots: bars | stations | frame
    needs_sigma = False                # its model must give measurement.sigma_mm > 0
    quantity = 'distance'              # predicted accuracy: 'distance' | 'position'
    pairs = True                       # the quantity is per pair of poses (else per pose)
    closed_loop = False                # poses must close a loop (the reachable set)
    min_poses = 1                      # fewer poses than this are refused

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
        if v.ndim == 1 and self.k == 1:
            v = v[:, None]
        if v.shape != (n, self.k):
            raise MeasurementError(f'measured values must be an ({n}, {self.k}) array '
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
