"""
Forward kinematics of the ball centre E, vectorised over poses, with analytic Jacobians.

One implementation for every convention: the model's chain is a list of elementary
motions (:mod:`.conventions`), each a rotation or a translation along an axis of the
current frame by a parameter plus, for a joint's own motion, the joint variable.
Walking the chain once gives, for every motion, its axis u and origin o in the base
frame; then for the ball centre E

    rotation about u through o :  dE/dx = u x (E - o)
    translation along u        :  dE/dx = u

which is the whole Jacobian (columns for every chain parameter and the tool point, and
for the joint variables q). Angles inside are radians, lengths millimetres; parameter
Jacobian columns are per file unit (per degree for angles, per millimetre for lengths),
joint columns per unit of q (radian, or metre for a prismatic joint).

**Mimic joints** (URDF ``<mimic>``): a mimic's motion is a step driven by its source's
column of q times the multiplier, plus its nominal offset; its source's encoder offset
adds through the multiplier too, so that offset's column sums over every segment it
drives (and the joint column of q sums its own motion, if on the chain, and theirs).

**Compliance under gravity** (a model with ``compliance:``): before the chain walk each
revolute joint's angle becomes theta_j + c_j tau_j(q), tau_j the gravity torque about its
axis of every body below it (:func:`gravity_torques`, from one walk of the same chain at
the spec's reference geometry). The walk then runs at those effective angles; the column
of c_j is joint j's own column times tau_j, and the joint columns carry the chain rule
through d(theta + c tau)/dq.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .conventions import M_TO_MM, ROTATION

DEG = math.pi / 180.0
_PAIRS = ((1, 2), (2, 0), (0, 1))          # the two frame axes a rotation about k mixes


# Inside, vectors over poses are (3, N) arrays: contiguous rows make each operation one
# pass over memory.
def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross product of (3, N) arrays (or a (3, N) and a (3, 1)), pose by pose."""
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    np.multiply(u[1], v[2], out=out[0])
    out[0] -= u[2] * v[1]
    np.multiply(u[2], v[0], out=out[1])
    out[1] -= u[0] * v[2]
    np.multiply(u[0], v[1], out=out[2])
    out[2] -= u[1] * v[0]
    return out


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@dataclass
class Kin:
    """
    Result of one chain walk over N poses.

    ``records`` keeps, per elementary motion, (parameter column, 'R' or 'T', axis in the
    base frame (3, N), origin (3, N) or None, joint column or -1, q scale, multiplier):
    all that the Jacobians need (the multiplier, (N,) or None, scales a parameter column
    pose by pose: a compliance column is its joint's times the torque). :meth:`project`
    gives u . dE/dp and u . dE/dq for a direction u per pose (the bar direction, for the
    residual) without forming the (N, 3, P) array;
    :meth:`jacobian` forms it (for propagating the covariance to ball positions).
    """

    E: np.ndarray                   # (N, 3) ball centre in the base frame, mm
    cols: tuple                     # three (3, N) columns of the last frame
    records: list
    n_params: int
    n_joints: int
    tool: np.ndarray                # (3,) parameter indices of tool.x, y, z
    dtheta_dq: np.ndarray | None = None     # (N, J, J) effective angles per q (compliance)
    torques: np.ndarray | None = None       # (N, J) gravity torques, N m (compliance)
    bend_dq: np.ndarray | None = None       # (N, 3, J) dE/dq through a column's bend
    bend_dw: np.ndarray | None = None       # (N, 3, J) its tilt per q, rad

    def _chain_q(self, dq: np.ndarray) -> np.ndarray:
        """Apply d(theta_eff)/dq to joint columns (J, ..., N) per effective angle."""
        if self.dtheta_dq is None:
            return dq
        return np.einsum('j...n,njk->k...n', dq, self.dtheta_dq)

    @property
    def R_end(self) -> np.ndarray:
        return np.stack(self.cols, axis=1).transpose(2, 0, 1)

    def _sweep(self, columns, shape: tuple, lever, turn, shift, tool_col):
        """
        Accumulate the parameter and joint columns of every record: the loop of both Jacobians.

        A rotation's column is ``turn(axis, lever(origin))`` (the lever computed once per
        origin, which the rotations of one joint -- urdf: its rpy and its motion -- share),
        a translation's ``shift(axis)``, tool.x, y, z's ``tool_col`` of the last frame's
        columns; each of the given ``shape`` per pose. Returns dp (P, ..., N) per file unit
        and dq (J, ..., N) per unit of q, the chain rule of compliance applied.
        """
        want = None if columns is None else set(int(c) for c in columns)
        n = len(self.E)
        dp = np.zeros((self.n_params,) + shape + (n,))
        dq = np.zeros((self.n_joints,) + shape + (n,))
        levers: dict = {}
        for col, kind, axis, org, qj, qs, mult in self.records:
            need_p = col >= 0 and (want is None or col in want)
            if not need_p and qj < 0:
                continue
            if kind == ROTATION:
                w = levers.get(id(org))
                if w is None:
                    w = levers[id(org)] = (lever(org), org)    # org kept: its id stays its own
                g = turn(axis, w[0])
                if need_p:               # += : a source's offset drives every mimic
                    dp[col] += g * DEG if mult is None else g * mult
            else:
                g = shift(axis)
                if need_p:
                    dp[col] += g if mult is None else g * mult
            if qj >= 0:
                dq[qj] += g * qs
        for k in range(3):
            if want is None or int(self.tool[k]) in want:
                dp[self.tool[k]] = tool_col(self.cols[k])
        return dp, self._chain_q(dq)

    def project(self, u: np.ndarray, columns=None) -> tuple[np.ndarray, np.ndarray]:
        """
        Project the Jacobians on u: u . dE/dp (N, P) per file unit, u . dE/dq (N, J) per unit of q.

        ``columns``: the parameter columns wanted (others, and those of parameters E does
        not depend on -- pivots, bars -- are zero); None for all. Without forming the
        (N, 3, P) array: u . (axis x (E - o)) = axis . ((E - o) x u).
        """
        u = np.ascontiguousarray(np.asarray(u, dtype=float).T)
        E = self.E.T
        dp, dq = self._sweep(columns, (), lambda org: _cross(E - org, u), _dot,
                             lambda axis: _dot(axis, u), lambda c: _dot(c, u))
        if self.bend_dq is not None:
            return dp.T, dq.T + np.einsum('nkj,kn->nj', self.bend_dq, u)
        return dp.T, dq.T

    def jacobians(self, columns=None) -> tuple[np.ndarray, np.ndarray]:
        """
        Return dE/dp (N, 3, P) per file unit and dE/dq (N, 3, J) per unit of q, in one pass.

        What an instrument that sees the whole point needs (three projections in one):
        a rotation's column is axis x (E - o), a translation's its axis. ``columns`` as
        :meth:`project`.
        """
        E = self.E.T
        dp, dq = self._sweep(columns, (3,), lambda org: E - org, _cross,
                             lambda axis: axis, lambda c: c)
        if self.bend_dq is not None:
            return dp.transpose(2, 1, 0), dq.transpose(2, 1, 0) + self.bend_dq
        return dp.transpose(2, 1, 0), dq.transpose(2, 1, 0)

    def angular(self, columns=None) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the last frame's angular velocity dw/dp (N, 3, P) per file unit and dw/dq.

        dw/dq (N, 3, J) per unit of q; w in the base frame, rad. What an instrument that
        sees the tool's orientation needs: a rotation's column is its axis, a
        translation's (and tool.x, y, z's) zero. ``columns`` as :meth:`project`.
        """
        zero = np.zeros((3, len(self.E)))
        dp, dq = self._sweep(columns, (3,), lambda org: None, lambda axis, _: axis,
                             lambda axis: zero, lambda c: zero)
        return dp.transpose(2, 1, 0), dq.transpose(2, 1, 0)

    def jacobian(self, columns=None) -> np.ndarray:
        """dE/dp (N, 3, P) per file unit (columns not wanted are zero)."""
        n = len(self.E)
        out = np.empty((n, 3, self.n_params))
        for k in range(3):
            e = np.zeros((n, 3))
            e[:, k] = 1.0
            out[:, k, :] = self.project(e, columns)[0]
        return out

    def joint_jacobian(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Return dE/dq (N, 3, J) in mm and the last frame's angular velocity dw/dq (N, 3, J).

        Per unit of q (radian; metre for a prismatic joint); w in the base frame, rad. A
        joint's rotation about u through o moves E by u x (E - o) and turns the frame
        about u; a translation along u moves E by u and turns nothing.
        """
        jp = self.jacobians(columns=())[1]
        jw = np.zeros((self.n_joints, 3, len(self.E)))
        for _, kind, axis, _, qj, qs, _ in self.records:
            if qj >= 0 and kind == ROTATION:
                jw[qj] += axis * qs
        jw = self._chain_q(jw).transpose(2, 1, 0)
        return jp, (jw if self.bend_dw is None else jw + self.bend_dw)


def forward(model, q: np.ndarray, jacobians: bool = True,
            vector: np.ndarray | None = None) -> Kin:
    """
    Ball centre E(q; p) for joint variables q (N, J): radians, metres for prismatic.

    ``vector`` overrides the model's parameter vector (same layout), which is how the
    solver evaluates trial points without building models. The frame is kept as three
    column arrays: a rotation about a local axis mixes two of them, a translation adds
    one to the origin, so no batched 3x3 products are needed. A model with compliance
    walks the chain at the effective angles (see the module's text).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n, nj = q.shape
    if nj != model.n_joints:
        raise ValueError(f'expected {model.n_joints} joint values per pose, got {nj}')
    vec = model.vector if vector is None else vector
    if getattr(model, 'bending', None) is not None:
        return _bent(model, q, jacobians, vec)
    comp = getattr(model, 'compliance', None)
    if comp is None or not comp.joints:
        return _walk(model, q, jacobians, vec)[0]
    tau, dtau = gravity_torques(model, q, derivatives=jacobians)
    slots = model.layout.compliance
    col = np.array([slots.get(j.name, -1) for j in model.moving], dtype=int)
    c = np.where(col >= 0, vec[np.maximum(col, 0)], 0.0) * DEG       # rad/(N m)
    mult = {j: tau[:, j] * DEG for j in np.flatnonzero(col >= 0)}
    kin = _walk(model, q + tau * c, jacobians, vec, compliance=(col, mult))[0]
    kin.torques = tau
    if jacobians:
        kin.dtheta_dq = np.eye(nj)[None] + c[None, :, None] * dtau
    return kin


def _bent(model, q: np.ndarray, jacobians: bool, vec: np.ndarray) -> Kin:
    """
    Walk a chain whose column bends under its load (``column_bending:``, see BendingSpec).

    From a walk at the spec's reference geometry: the lever r (m) of the measured point
    from the column's top, the tilt per unit of b, g = L (r x g^), and the top's shift,
    (L / 2) g x a, both taken into the top's own frame, so that the bend depends on q
    alone and moves with the chain above it. The walk then turns and shifts the frame at
    the top by b times those. Jacobians: b's column is a rotation about g through the top
    plus the shift per b (exact); the joint columns gain d theta / dq x (E - top) + d shift
    / dq (``bend_dq``; to first order in the tilt, a few milliradians).
    """
    spec = model.bending
    col = model.layout.index(spec.param)
    beta = vec[col] * DEG                                       # rad / m^2
    jc = model.joint_names.index(spec.joint)
    mark: dict = {}
    ref, _ = _walk(model, q, jacobians, spec.ref, mark=(spec.step, mark))
    top, R = mark['o'], mark['cols']
    r = (ref.E.T - top) * 1e-3                                  # (3, N) m
    down = np.asarray(spec.gravity, dtype=float) / np.linalg.norm(spec.gravity)
    g3 = np.broadcast_to(down[:, None], r.shape)
    a = -g3                                                     # the column's axis
    L = q[:, jc] + spec.length0 * 1e-3                          # (N,) m
    rg = _cross(r, g3)
    g = L * rg                                                  # tilt per unit of b
    half = 0.5 * L * M_TO_MM
    sh = half * _cross(g, a)                                    # shift per unit, mm

    def local(v):
        return np.array([_dot(R[k], v) for k in range(3)])

    gl, sl = local(g), local(sh)
    kin, links = _walk(model, q, jacobians, vec, bend=(spec.step, (col, beta, gl, sl)))
    if not jacobians:
        return kin
    dE = ref.jacobians(columns=())[1]                           # (N, 3, J) mm
    tk = Kin(top.T, tuple(R), ref.records[:mark['n']], ref.n_params, ref.n_joints, ref.tool)
    dtop, wtop = tk.joint_jacobian()                            # the top's motion per q
    dr = (dE - dtop) * 1e-3                                     # (N, 3, J) m
    n, nj = q.shape
    cur = links['top_cols']
    lever = kin.E.T - links['top']                              # (3, N) mm, bent
    extra = np.empty((n, 3, nj))
    dw = np.empty((n, 3, nj))
    for j in range(nj):
        dg = L * _cross(dr[:, :, j].T, g3)                      # d g / dq_j, world
        ds = half * _cross(dg, a)
        if j == jc:
            dg = dg + rg
            ds = ds + half * _cross(rg, a) + 0.5 * M_TO_MM * _cross(g, a)
        w = wtop[:, :, j].T                                     # the top frame's turn
        dgl = local(dg - _cross(w, g))
        dsl = local(ds - _cross(w, sh))
        dth = beta * (dgl[0] * cur[0] + dgl[1] * cur[1] + dgl[2] * cur[2])
        dsh = beta * (dsl[0] * cur[0] + dsl[1] * cur[1] + dsl[2] * cur[2])
        extra[:, :, j] = (_cross(dth, lever) + dsh).T
        dw[:, :, j] = dth.T
    kin.bend_dq, kin.bend_dw = extra, dw
    return kin


def _walk(model, q: np.ndarray, jacobians: bool, vec: np.ndarray, compliance=None,
          frames: bool = False, mark=None, bend=None):
    """
    Walk the chain once at joint variables q: the Kin and, with ``frames``, the links.

    ``compliance``: (column of each joint's compliance or -1, {joint: (N,) multiplier})
    adds a record per compliant joint: its own motion's column, scaled by the torque.
    ``frames``: also return, per moving joint, its motion's axis and origin and the
    frame (origin, three columns) at the end of its steps, all (3, N) in the base frame.
    ``mark``: (step index, dict) keeps the frame there (``o``, ``cols``) and how many
    records precede it (``n``). ``bend``: (step index, (column, b in rad/m^2, tilt and
    shift per unit of b in the frame's own axes, (3, N))) turns and shifts the frame there
    (a column's bend) and records b's columns; the frame after it is returned as the
    links' ``top`` and ``top_cols``.
    """
    n = len(q)
    cols = [np.zeros((3, n)) for _ in range(3)]
    for k in range(3):
        cols[k][k] = 1.0
    o = np.zeros((3, n))
    qt = np.ascontiguousarray(q.T)
    records = []
    links: dict = {}
    at_mark = mark[0] if mark is not None else -1
    at_bend = bend[0] if bend is not None else -1
    for si, st in enumerate(model.steps):
        if si == at_mark:
            mark[1].update(o=o, cols=list(cols), n=len(records))
        if si == at_bend:
            o, cols = _bend_frame(o, cols, records, jacobians, *bend[1])
            links['top'], links['top_cols'] = o, list(cols)
        val = vec[st.param] if st.param >= 0 else 0.0
        if st.src_param >= 0:                   # a mimic: its nominal offset, its source's
            val = val + st.const + vec[st.src_param] * st.src_scale
        if st.axis >= 0:
            axis = cols[st.axis] if st.sign > 0 else -cols[st.axis]
        else:
            a = st.vec
            axis = a[0] * cols[0] + a[1] * cols[1] + a[2] * cols[2]
        if frames and st.joint >= 0:
            links[st.joint] = {'axis': axis, 'origin': o, 'rotation': st.kind == ROTATION}
        if st.kind == ROTATION:
            if jacobians:
                records.append((st.param, ROTATION, axis, o, st.joint, st.q_scale, None))
                if st.src_param >= 0:
                    records.append((st.src_param, ROTATION, axis, o, -1, 1.0,
                                    st.src_scale * DEG))
                if compliance is not None and st.joint >= 0 and compliance[0][st.joint] >= 0:
                    records.append((int(compliance[0][st.joint]), ROTATION, axis, o, -1,
                                    1.0, compliance[1][st.joint]))
            if st.joint >= 0:
                ang = st.sign * (qt[st.joint] * st.q_scale + val * DEG)
                c, s = np.cos(ang), np.sin(ang)
            elif val != 0.0:
                c, s = math.cos(st.sign * val * DEG), math.sin(st.sign * val * DEG)
            else:
                if frames and st.end_of >= 0:
                    links.setdefault(st.end_of, {})['frame'] = (o, list(cols))
                continue
            if st.axis >= 0:
                a, b = _PAIRS[st.axis]
                ca, cb = cols[a], cols[b]
                if st.joint < 0 and val in (90.0, -90.0):     # a quarter turn: swap axes
                    cols[a], cols[b] = (cb, -ca) if st.sign * val > 0 else (-cb, ca)
                else:
                    na = ca * c
                    na += s * cb
                    nb = cb * c
                    nb -= s * ca
                    cols[a], cols[b] = na, nb
            else:
                # Rodrigues about the frame's unit vector w = axis:
                # col_k' = c col_k + s (w x col_k) + (1 - c) a_k w
                new = []
                for k in range(3):
                    nk = c * cols[k] + s * _cross(axis, cols[k])
                    if st.vec[k] != 0.0:
                        nk += ((1.0 - c) * st.vec[k]) * axis
                    new.append(nk)
                cols = new
        else:
            if jacobians:
                records.append((st.param, 'T', axis, None, st.joint, st.q_scale, None))
                if st.src_param >= 0:
                    records.append((st.src_param, 'T', axis, None, -1, 1.0, st.src_scale))
            if st.joint >= 0:
                o = o + (qt[st.joint] * st.q_scale + val) * axis
            elif val != 0.0:
                o = o + val * axis
        if frames and st.end_of >= 0:
            links.setdefault(st.end_of, {})['frame'] = (o, list(cols))
    tool = model.layout.tool
    E = o + vec[tool[0]] * cols[0] + vec[tool[1]] * cols[1] + vec[tool[2]] * cols[2]
    return Kin(E.T, tuple(cols), records, len(vec), q.shape[1], tool), links


def _bend_frame(o, cols, records, jacobians, col, beta, gl, sl):
    """
    Turn the frame (o, cols) by beta gl and shift it by beta sl, both in its own axes.

    With ``jacobians``, record the bend parameter's columns (file unit deg/m^2): a
    rotation about g (gl in the base frame) through the shifted origin and a translation
    along s, each per radian of the parameter.
    """
    per_theta = gl[0] * cols[0] + gl[1] * cols[1] + gl[2] * cols[2]
    per_shift = sl[0] * cols[0] + sl[1] * cols[1] + sl[2] * cols[2]
    theta = beta * per_theta
    o = o + beta * per_shift
    ang = np.sqrt(_dot(theta, theta))
    safe = np.where(ang > 0.0, ang, 1.0)
    w = theta / safe
    c, s = np.cos(ang), np.sin(ang)
    cols = [c * ck + s * _cross(w, ck) + (1.0 - c) * _dot(w, ck) * w for ck in cols]
    if jacobians:
        records.append((col, ROTATION, per_theta, o, -1, 1.0, DEG))
        records.append((col, 'T', per_shift, None, -1, 1.0, DEG))
    return o, cols


def gravity_torques(model, q: np.ndarray, derivatives: bool = True
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """
    Return the gravity torque about every moving joint's axis, (N, J) N m, and d tau / dq.

    tau_j = a_j . (L_j x g), L_j = sum over the bodies b at or below joint j of
    m_b (c_b - o_j) (kg m), a_j and o_j the joint's axis and a point on it, c_b a body's
    centre of mass, g the gravity; from one walk of the chain at the compliance spec's
    reference geometry, so tau depends on q alone. Prismatic joints carry no torque (0).
    The derivative (N, J, J), per q unit: a revolute joint k above j turns a_j and L_j
    together, (a_k x a_j) . (L_j x g) + a_j . ((a_k x L_j) x g); one at or below j turns
    only the bodies below k, a_j . ((a_k x L_k) x g); a prismatic joint k at or below j
    shifts them, a_j . ((M_k a_k) x g) per metre (M_k their mass); above j, nothing.
    """
    comp = model.compliance
    n, nj = q.shape
    kin, links = _walk(model, q, False, comp.ref, frames=True)
    g = np.asarray(comp.gravity, dtype=float)[:, None]                   # (3, 1)
    m = np.asarray(comp.mass, dtype=float)
    com = np.asarray(comp.com, dtype=float)
    c = np.empty((nj, 3, n))
    for j in range(nj):
        org, fc = links[j]['frame']
        c[j] = (org + com[j, 0] * fc[0] + com[j, 1] * fc[1] + com[j, 2] * fc[2]) * 1e-3
    a = np.array([links[j]['axis'] for j in range(nj)])                  # (J, 3, N)
    o = np.array([links[j]['origin'] for j in range(nj)]) * 1e-3         # (J, 3, N) m
    rot = np.array([links[j]['rotation'] for j in range(nj)])
    # suffix sums: M_j, S_j = sum_{b >= j} m_b c_b; L_j = S_j - M_j o_j
    mc = m[:, None, None] * c
    S = np.cumsum(mc[::-1], axis=0)[::-1]
    M = np.cumsum(m[::-1])[::-1]
    L = S - M[:, None, None] * o                                         # (J, 3, N)
    Lg = np.stack([_cross(L[j], g) for j in range(nj)])
    tau = np.where(rot[:, None], _dot(a.transpose(1, 0, 2), Lg.transpose(1, 0, 2)), 0.0).T
    if not derivatives:
        return tau, None
    d = np.zeros((n, nj, nj))
    for j in range(nj):
        if not rot[j]:
            continue
        for k in range(nj):
            if k < j:
                if rot[k]:
                    d[:, j, k] = (_dot(_cross(a[k], a[j]), Lg[j])
                                  + _dot(a[j], _cross(_cross(a[k], L[j]), g)))
            elif rot[k]:
                d[:, j, k] = _dot(a[j], _cross(_cross(a[k], L[k]), g))
            else:
                d[:, j, k] = _dot(a[j], _cross(M[k] * a[k], g))
    return tau, d
