"""
Forward kinematics of the ball centre E, vectorised over poses, with analytic Jacobians.

More in docs/modules.md, ``rvcal_ros/model/kinematics.py``.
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
    walks the chain at the effective angles (see docs/modules.md).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n, nj = q.shape
    if nj != model.n_joints:
        raise ValueError(f'expected {model.n_joints} joint values per pose, got {nj}')
    vec = model.vector if vector is None else vector
    if getattr(model, 'bending', None) is not None:
        return _bent(model, q, jacobians, vec)
    comp = getattr(model, 'compliance', None)
    if comp is None or not (comp.joints or comp.backlash):
        return _walk(model, q, jacobians, vec)[0]
    qe, compliance, dq = _compliant(model, q, jacobians, vec)
    kin = _walk(model, qe, jacobians, vec, compliance=compliance)[0]
    kin.torques, kin.dtheta_dq = compliance[2], dq
    return kin


def _compliant(model, q: np.ndarray, jacobians: bool, vec: np.ndarray):
    """
    Return q_eff = q + c F + b tanh(F / w) / 2, the walk's ``compliance``, d q_eff / dq.

    A backlash of sign 'approach' adds - b s / 2 instead, s each pose's approach
    direction (the spec's table; constant in q, so nothing in d q_eff / dq).

    ``compliance``: ([per block: the column of each joint's parameter or -1], [per block:
    {joint: (N,) q_eff per file unit of the parameter}], the loads F (N, J)); the blocks
    are the compliances c (deg/(N m) revolute, mm/N prismatic) and the backlashes b (deg,
    mm), F the gravity loads (:func:`gravity_torques`), w the spec's width.
    """
    comp = model.compliance
    tau, dtau = gravity_torques(model, q, derivatives=jacobians)
    slots = model.layout.compliance
    names = [j.name for j in model.moving]
    col = np.array([slots.get(n, -1) for n in names], dtype=int)
    unit = np.array([1e-3 if j.prismatic else DEG for j in model.moving])   # -> rad, m
    c = np.where(col >= 0, vec[np.maximum(col, 0)], 0.0) * unit
    mult = {j: tau[:, j] * unit[j] for j in np.flatnonzero(col >= 0)}
    qe = q + tau * c
    dqe = c[None, :, None] * dtau if jacobians else None
    cols, mults = [col], [mult]
    if comp.backlash:
        bcol = np.array([model.layout.index(f'{n}.backlash') if n in comp.backlash else -1
                         for n in names], dtype=int)
        b = np.where(bcol >= 0, vec[np.maximum(bcol, 0)], 0.0) * unit
        approach = comp.sign == 'approach'
        if approach:        # the link lags its encoder against the last motion: -s b / 2
            th = -(comp.approach.signs(q) if comp.approach is not None else np.zeros(q.shape))
        else:
            th = np.tanh(tau / comp.width)
        qe = qe + 0.5 * b * th
        cols.append(bcol)
        mults.append({j: 0.5 * th[:, j] * unit[j] for j in np.flatnonzero(bcol >= 0)})
        if jacobians and not approach:
            dqe = dqe + (0.5 * b / comp.width)[None, :, None] * (1.0 - th ** 2)[:, :, None] \
                * dtau
    dq = np.eye(q.shape[1])[None] + dqe if jacobians else None
    return qe, (cols, mults, tau), dq


def _bent(model, q: np.ndarray, jacobians: bool, vec: np.ndarray) -> Kin:
    """
    Walk a chain whose column bends under its load (``column_bending:``, see BendingSpec).

    From a walk at the spec's reference geometry: the lever r (m) of the measured point
    from the column's top, the tilt per unit of b, g = L (r x g^), and the top's shift,
    (L / 2) g x a, both taken into the top's own frame, so that the bend depends on q
    alone and moves with the chain above it. The walk then turns and shifts the frame at
    the top by b times those. Jacobians: b's column is a rotation about g through the top
    plus the shift per b (exact); the joint columns gain d theta / dq x (E - top) + d shift
    / dq (``bend_dq``; to first order in the tilt, a few milliradians). With a
    ``compliance:`` block too, the walk runs at the compliant joint values (the bend is of
    the measured q, as the torques are).
    """
    spec = model.bending
    col = model.layout.index(spec.param)
    beta = vec[col] * DEG                                       # rad / m^2
    jc = model.joint_names.index(spec.joint)
    mark: dict = {}
    ref, _ = _walk(model, q, jacobians, spec.ref, mark=(spec.step, mark))
    top, R = mark['o'], mark['cols']
    r = (ref.E.T - top) * 1e-3                                  # (3, N) m
    up = -np.asarray(spec.gravity, dtype=float) / np.linalg.norm(spec.gravity)
    a = np.broadcast_to(up[:, None], r.shape)                   # the column's axis
    load = spec.gravity if spec.load is None else spec.load
    down = np.asarray(load, dtype=float) / np.linalg.norm(load)
    g3 = np.broadcast_to(down[:, None], r.shape)
    L = q[:, jc] + spec.length0 * 1e-3                          # (N,) m
    rg = _cross(r, g3)
    gm = L * rg                                                 # the moment's tilt per b
    half = 0.5 * L * M_TO_MM
    sh = half * _cross(gm, a)                                   # shift per unit, mm
    g = gm
    tilted = spec.load is not None
    if tilted:              # a tilted robot: the weight's part across the column bends it
        ag = _cross(a, g3)
        perp = g3 - _dot(g3, a) * a
        g = gm + 0.5 * L ** 2 * ag
        sh = sh + (L ** 3 / 3.0) * M_TO_MM * perp

    def local(v):
        return np.array([_dot(R[k], v) for k in range(3)])

    gl, sl = local(g), local(sh)
    comp, qe, dqe = getattr(model, 'compliance', None), q, None
    if comp is not None and (comp.joints or comp.backlash):   # walk at the compliant values
        qe, comp, dqe = _compliant(model, q, jacobians, vec)
    else:
        comp = None
    kin, links = _walk(model, qe, jacobians, vec, compliance=comp,
                       bend=(spec.step, (col, beta, gl, sl)))
    if comp is not None:
        kin.torques, kin.dtheta_dq = comp[2], dqe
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
            ds = ds + half * _cross(rg, a) + 0.5 * M_TO_MM * _cross(gm, a)
            if tilted:
                dg = dg + L * ag
                ds = ds + L ** 2 * M_TO_MM * perp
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

    ``compliance``: ([per block: column of each joint's parameter or -1], [per block:
    {joint: (N,) multiplier}], ...) adds a record per block and step a compliant joint
    drives: its motion's column, scaled by the load (and a mimic's multiplier).
    ``frames``: also return, per moving joint, its motion's axis and origin and the
    frame (origin, three columns) at the end of its steps, and the same per moving
    segment (``segments``: a mimic's step too, with its
    joint column and its motion per SI unit of q), all (3, N) in the base frame.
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
            links.setdefault('segments', []).append(
                {'axis': axis, 'origin': o, 'rotation': st.kind == ROTATION, 'joint': st.joint,
                 'k': st.q_scale * (1.0 if st.kind == ROTATION else 1.0 / M_TO_MM),
                 'mimic': st.src_param >= 0})
        if st.kind == ROTATION:
            if jacobians:
                records.append((st.param, ROTATION, axis, o, st.joint, st.q_scale, None))
                if st.src_param >= 0:
                    records.append((st.src_param, ROTATION, axis, o, -1, 1.0,
                                    st.src_scale * DEG))
                if compliance is not None and st.joint >= 0:
                    for bc, bm in zip(compliance[0], compliance[1]):
                        if bc[st.joint] >= 0:
                            records.append((int(bc[st.joint]), ROTATION, axis, o, -1, 1.0,
                                            bm[st.joint] * st.q_scale))
            if st.joint >= 0:
                ang = st.sign * (qt[st.joint] * st.q_scale + val * DEG)
                c, s = np.cos(ang), np.sin(ang)
            elif val != 0.0:
                c, s = math.cos(st.sign * val * DEG), math.sin(st.sign * val * DEG)
            else:
                if frames and st.end_of >= 0:
                    _frame_end(links, st, o, cols)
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
                if compliance is not None and st.joint >= 0:
                    for bc, bm in zip(compliance[0], compliance[1]):
                        if bc[st.joint] >= 0:
                            records.append((int(bc[st.joint]), 'T', axis, None, -1, 1.0,
                                            bm[st.joint] * st.q_scale))
            if st.joint >= 0:
                o = o + (qt[st.joint] * st.q_scale + val) * axis
            elif val != 0.0:
                o = o + val * axis
        if frames and (st.end_of >= 0 or (st.joint >= 0 and st.src_param >= 0)):
            _frame_end(links, st, o, cols)
    tool = model.layout.tool
    E = o + vec[tool[0]] * cols[0] + vec[tool[1]] * cols[1] + vec[tool[2]] * cols[2]
    return Kin(E.T, tuple(cols), records, len(vec), q.shape[1], tool), links


def _frame_end(links: dict, st, o, cols) -> None:
    """Keep the frame at the end of a joint's steps (a mimic's: after its motion)."""
    if st.end_of >= 0:
        links.setdefault(st.end_of, {})['frame'] = (o, list(cols))
    seg = links.get('segments')
    if seg and 'frame' not in seg[-1]:
        seg[-1]['frame'] = (o, list(cols))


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
    Return the gravity load on every measured joint, (N, J), and d F / dq (N, J, J).

    Per moving segment s of the chain (a mimic joint too): a revolute one carries the
    torque F_s = a_s . (L_s x g) (N m), L_s = sum over the bodies b at or below s of
    m_b (c_b - o_s) (kg m), a_s and o_s its axis and a point on it, c_b a body's centre
    of mass, g the gravity; a prismatic one the force along its axis, F_s = M_s a_s . g
    (N), M_s the mass at or below it. A measured joint carries the loads of the segments
    it drives, each times its motion per unit of q (a mimic's multiplier): F_j = sum k_s
    F_s (virtual work). From one walk of the chain at the compliance spec's reference
    geometry, so F depends on q alone. The derivative, per q unit, through each segment
    t's motion: a revolute t above s turns a_s and L_s together, (a_t x a_s) . (L_s x g)
    + a_s . ((a_t x L_s) x g) (a prismatic s: M_s (a_t x a_s) . g); one at or below s turns
    only the bodies below t, a_s . ((a_t x L_t) x g); a prismatic t at or below s shifts
    them, a_s . ((M_t a_t) x g) per metre; otherwise nothing.
    """
    comp = model.compliance
    n, nj = q.shape
    kin, links = _walk(model, q, False, comp.ref, frames=True)
    seg = links.get('segments', [])
    ns = len(seg)
    g = np.asarray(comp.gravity, dtype=float)[:, None]                   # (3, 1)
    m = np.zeros(ns)
    com = np.zeros((ns, 3))
    m[:len(comp.mass)] = np.asarray(comp.mass, dtype=float)[:ns]
    com[:len(comp.com)] = np.asarray(comp.com, dtype=float).reshape(-1, 3)[:ns]
    c = np.empty((ns, 3, n))
    for s_ in range(ns):
        org, fc = seg[s_]['frame']
        c[s_] = (org + com[s_, 0] * fc[0] + com[s_, 1] * fc[1] + com[s_, 2] * fc[2]) * 1e-3
    a = np.array([sg['axis'] for sg in seg]).reshape(ns, 3, n)
    o = np.array([sg['origin'] for sg in seg]).reshape(ns, 3, n) * 1e-3  # m
    rot = np.array([sg['rotation'] for sg in seg], dtype=bool)
    jt = np.array([sg['joint'] for sg in seg], dtype=int)
    k = np.array([sg['k'] for sg in seg], dtype=float)
    # suffix sums: M_s, S_s = sum_{b >= s} m_b c_b; L_s = S_s - M_s o_s
    mc = m[:, None, None] * c
    S = np.cumsum(mc[::-1], axis=0)[::-1]
    M = np.cumsum(m[::-1])[::-1]
    L = S - M[:, None, None] * o                                         # (S, 3, N)
    Lg = np.stack([_cross(L[s_], g) for s_ in range(ns)]) if ns else np.zeros((0, 3, n))
    load = np.empty((ns, n))
    for s_ in range(ns):
        load[s_] = (_dot(a[s_], Lg[s_]) if rot[s_] else M[s_] * _dot(a[s_], g))
    tau = np.zeros((n, nj))
    for s_ in range(ns):
        tau[:, jt[s_]] += k[s_] * load[s_]
    if not derivatives:
        return tau, None
    d = np.zeros((n, nj, nj))
    for s_ in range(ns):
        for t in range(ns):
            if rot[s_]:
                if t < s_:
                    if not rot[t]:
                        continue
                    v = (_dot(_cross(a[t], a[s_]), Lg[s_])
                         + _dot(a[s_], _cross(_cross(a[t], L[s_]), g)))
                elif rot[t]:
                    v = _dot(a[s_], _cross(_cross(a[t], L[t]), g))
                else:
                    v = _dot(a[s_], _cross(M[t] * a[t], g))
            elif t < s_ and rot[t]:
                v = M[s_] * _dot(_cross(a[t], a[s_]), g)
            else:
                continue
            d[:, jt[s_], jt[t]] += k[s_] * k[t] * v
    return tau, d
