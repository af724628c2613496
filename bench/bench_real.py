"""
Real data: the TIAGo arm against motion capture, and an arm on a lifting column.

Run by hand: .venv/bin/python bench/bench_real.py PATH...    (PATH: the tiago_mocap folder
and/or the hilti_column folder; each is recognised by its files)

**The column robot** (the ``hilti_column`` folder: ``flat.yaml`` and ``trailblazer.urdf``
of Hilti-Research/construction_robot_stationing_datasets, CC BY-NC-SA 3.0; J. Kindle et
al., IEEE RA-L 10(1), 2025; read at run time, never copied, nothing derived written): the
URDF imported as drawn, ``base_link`` -> ``tool_link`` (the two column stages are
``<mimic>`` joints of the measured ``column_prismatic_joint``, which is off the chain), a
``point`` instrument (the prism, nominally (1.018, -100.910, 335.656) mm in ``tool_link``,
sigma 0.75 mm per axis, the total station's datasheet) with ``frame: auto``. The README's
split: trained on the column heights 1.98, 3.22 and 3.87 m, judged on 2.72 and 3.67 m with
nothing re-estimated. Rows: registration only (frame and prism), + joint offsets, per-joint
origins (``free: auto`` without priors: the identifiable set), MAP (every joint parameter,
1 mm / 0.2 deg priors), each of the last two with the column's bending under its load
(``column_bending:``, one parameter), and the automatic choice (``prior_scale: auto``:
the prior scale and whether to estimate the bending, by 10-fold cross-validation on the
training poses); each with the default robust fit and with ``robust`` off
(``--no-robust``). Then the floor's other blocks (:func:`hilti_blocks`): the arm's
compliance under gravity (joints 1-4), its backlash on the flank the load holds
(joints 1-4), and their combinations with the bending, each without priors and with
``prior_scale: auto`` (the CV RMS with and without the blocks printed), and the CV's
choice among the block sets (the lowest 10-fold CV RMS, fewer parameters on a tie).
The rows ``... +app``: the backlash on the flank of each joint's last motion instead
(``sign: approach``, the directions from the recorded order, :func:`hilti_approach`).
Under each fit with a block: the held-out figure of what ``rvcal export`` writes (a URDF
carries none: the geometry-only fit). ``BENCH_HILTI_ROWS=label,label`` runs only those.

**The column robot moved** (:func:`placement_rows`): the calibration made on all of
flat.yaml (one calibration per placement, as the README's reference) judged at every other
``*.yaml`` of the folder (the dataset's six other placements, flat.yaml's schema; none in
the shared folder) and at ``--placements FILE|DIR``: per station (a column height and a
solution space, 0 and 7 as the publication) the frame re-registered on the four
stationing points whose ``doosan_cmd`` form the publication's square (and the dataset
example's cross) with :func:`rvcal_ros.estimation.register.register` (what ``rvcal verify
--register role=stationing --register-per station`` runs), the evaluation points judged:
norm RMSE, r95 horizontal and r95 |z| (mm, the total station's levelled frame), per file
and over the other placements; the gravity fixed (the model's), following each
registered frame (``gravity='frame'``; the calibration's gravity from its own frame too:
:func:`gravity_calibrate`) or the base accelerometer's (its mount from flat.yaml). Flat
itself is judged as a placement: with that calibration (its own poses) and with the
training split's judged on the held-out heights' stations. A calibrated row also prints,
per gravity mode, ``pred P real R (cal/reg/rows A/B/C)``: the registered prediction of
``rvcal verify`` (each station registered with the calibration's weights), the RMS it
realises, and the prediction's parts (:func:`placement_prediction`). ``--synthetic-placements DIR``
writes tilted placements (:func:`synthetic_placements`, outside the project) and judges
them; ``--placements-only`` skips the model rows above; ``BENCH_PLACEMENT_ROWS=label,..``
runs those rows (any of the model rows' labels; default PLACEMENT_ROWS).

**TIAGo**: fitted on one day, judged on another.

The data and the URDF are read from PATH at run time and never copied: the posture files
are the FIGAROH project's examples (Apache-2.0, CNRS and Toward SAS; data by Thanh Nguyen
et al.), the URDF is PAL Robotics' TIAGo description (CC BY-NC-ND 3.0). FIGAROH's
published figures are printed beside ours with that attribution.

The model: this project's URDF import of the chain ``base_footprint`` ->
``wrist_ft_tool_link`` (fixed joints included, the prismatic torso and seven revolute
joints), ``--compliance`` (the bodies below each joint from the URDF's inertials, the
gripper included), a ``point`` instrument (the BL marker, ``x1,y1,z1``; sigma 0.2 mm, the
median spread of a marker over a plateau) with the sensor frame started by registration
(``frame: auto``). The marker's position in the tip frame is started by alternating that
registration with the linear least squares of the marker (the model's tool point: a
user gives a rough one; here none is known). Fitted on the training file
(2021-11-30, 37 postures), evaluated on the validation file (2021-11-26, 62 postures)
with nothing re-estimated: norm RMSE of the marker (mm), per axis, max, and the predicted
held-out RMSE (:func:`rvcal_ros.estimation.accuracy.predicted_residuals`: the parameters'
uncertainty, the noise model and the floor the goodness of fit found).

Columns ``cv``, ``pred*``, ``p*/v``: the 10-fold cross-validated residual on the training
postures (:mod:`rvcal_ros.estimation.crossval`) and the prediction widened by it as
``rvcal calibrate`` widens its predicted accuracy (only where the folds exceed the
forecast's 99 % point). ``automatic choice`` is what ``rvcal import`` gives by default
(the compliance block from the URDF's inertials, ``prior_scale: auto``).

Rows: registration only (frame and marker: the nominal baseline), joint offsets, MAP
geometry (``free: auto``, the layout's default priors: origins 1 mm / 0.5 deg, encoder
zeros 5 deg / 10 mm, the marker 50 mm), MAP + compliance (one compliance per revolute
joint), and the automatic choice (``prior_scale: auto``: the prior scale and the
compliance chosen by 10-fold cross-validation on the training postures).

The ball-bar-like variant: each posture's distance from BL to three fixed points of the
motion-capture frame (the centroid of the training BL points, and that point moved
+300 mm in x and in y), calibrated as a ``distance`` instrument (absolute, sigma 0.2 mm)
with three stations (every posture seen from each) and with one (the centroid); the
stations' positions in the robot's base frame start from the registration-only fit and
are estimated. Held-out: the RMS of the validation postures' distance residuals.

Under each fit with compliance: what ``rvcal export`` writes, held out on the validation
postures: the geometry-only calibration (:func:`rvcal_ros.estimation.calibrate.geometry_fit`,
the geometry fitted without the compliance block, stored as the result's
``geometry_only``), beside the full fit's geometry with its compliances dropped (what the
export wrote before: a URDF carries no compliance) and the full model.

The CSV files are read as ``rvcal calibrate`` reads them (the pose tables of
:mod:`rvcal_ros.poses.table`, ``--columns x=x1,y=y1,z=z1``).
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvcal_ros.estimation.accuracy import predicted_residuals  # noqa: E402
from rvcal_ros.estimation.calibrate import calibrate, geometry_fit  # noqa: E402
from rvcal_ros.estimation.crossval import cross_validate  # noqa: E402
from rvcal_ros.estimation.misfit import (  # noqa: E402
    decision_line, misfit_line, together_line)
from rvcal_ros.measurement import measurement_of  # noqa: E402
from rvcal_ros.measurement.point import register  # noqa: E402
from rvcal_ros.model import model_from_dict  # noqa: E402
from rvcal_ros.model.kinematics import forward  # noqa: E402
from rvcal_ros.model.robot import with_approach  # noqa: E402
from rvcal_ros.model.urdf import model_dict_from_urdf, parse_urdf  # noqa: E402
from rvcal_ros.poses.table import read_table  # noqa: E402

TRAIN = 'qualisys_2021-11-30_static_postures.csv'
VALID = 'qualisys_2021-11-26_static_postures.csv'
URDF = 'tiago_48_schunk.urdf'
BASE, TIP = 'base_footprint', 'wrist_ft_tool_link'
SIGMA_MM = 0.2
COLUMNS = {'x': 'x1', 'y': 'y1', 'z': 'z1'}       # BL, the marker FIGAROH's figures use
# FIGAROH's published norm RMSE of BL (mm), fitted on training: (training, validation)
FIGAROH = {'registration only': (3.37, 4.87), 'joint offsets': (2.88, 4.23),
           '31 geometric parameters': (1.64, 3.07)}


def read_postures(path: Path, model) -> tuple[np.ndarray, np.ndarray]:
    """Return the joint values (N, J) (rad; m for the torso) and BL (N, 3) in mm."""
    table = read_table(path, model, COLUMNS)
    return table.q, table.values


def base_dict(path: Path) -> dict:
    """Return the point model's dict of the URDF chain, with its compliance block aside."""
    src = path / URDF
    doc = parse_urdf(src.read_bytes(), str(src))
    d = model_dict_from_urdf(doc, BASE, TIP, '0,0,0', '0,0,0', 1.0, name='tiago',
                             compliance=True)
    for k in ('pivot', 'bar_length', 'uncertainty'):
        d.pop(k)
    d['measurement'] = {'type': 'point', 'sigma_mm': SIGMA_MM, 'frame': 'auto'}
    return d


def marker_start(model, q: np.ndarray, p: np.ndarray):
    """
    Return the marker in the tip frame and the sensor frame (R, t) that fit it best.

    Alternating a rigid registration of the model's points (scipy's align_vectors, the
    product's own) with the linear least squares of the marker given the frame.
    """
    t = np.zeros(3)
    for _ in range(50):
        m = model.with_values(dict(zip(('tool.x', 'tool.y', 'tool.z'), t)))
        kin = forward(m, q)
        R, T = register(kin.E, p)
        E0 = kin.E - np.einsum('nij,j->ni', kin.R_end, t)
        A = np.einsum('ij,njk->nik', R, kin.R_end).reshape(-1, 3)
        t_new = np.linalg.lstsq(A, (p - E0 @ R.T - T).reshape(-1), rcond=None)[0]
        if np.max(np.abs(t_new - t)) < 1e-9:
            t = t_new
            break
        t = t_new
    m = model.with_values(dict(zip(('tool.x', 'tool.y', 'tool.z'), t)))
    R, T = register(forward(m, q).E, p)
    return t, R, T


def _point_errors(res, qt, pt, qv, pv):
    """Return a point fit's errors (mm) at its training and judged poses, and the prediction."""
    cal = res.calibrated
    kind = measurement_of(cal)
    pred = float(np.sqrt(np.mean(predicted_residuals(res, qv) ** 2)))
    return kind.predict(cal, qt) - pt, kind.predict(cal, qv) - pv, pred


def norm_rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def exported(model, res, q, values, setup, held_out) -> tuple[float, float] | None:
    """
    Return the held-out figure of what rvcal export writes, before and now (None: no bend).

    Before: the full fit's geometry with its compliances dropped (a URDF carries none);
    now: the geometry-only calibration (:func:`geometry_fit`, fitted without the block).
    """
    cal = res.calibrated
    if not cal.bends:
        return None
    geo, why = geometry_fit(model, res, q, setup=setup, values=values)
    bare = cal.with_values({n: 0.0 for n in cal.compliance_names})
    return held_out(bare), (held_out(geo.calibrated) if geo is not None else float('nan'))


def _crossval(res, pred: float):
    """
    Return the 10-fold cross-validation of a fit and the held-out prediction it widens.

    As ``rvcal calibrate`` widens its predicted accuracy (:func:`rvcal_ros.estimation.
    crossval.widen`): beyond the forecast's 99 % point the excess mean square per pose
    the folds show is added to the predicted held-out residual.
    """
    cv = cross_validate(res)
    if not cv.exceeds:
        return cv, pred
    return cv, float(np.sqrt(pred ** 2 + max(cv.rms_mm ** 2 - cv.predicted_mm ** 2, 0.0)))


def point_rows(d: dict, comp: dict, joints: list[str], train, valid) -> list[dict]:
    qt, pt = train
    qv, pv = valid
    offsets = [f'{j}.{"offset" if j.startswith("torso") else "theta_offset"}' for j in joints]
    tool = ['tool.x', 'tool.y', 'tool.z']
    cases = [('registration only', tool, False, 1.0),
             ('joint offsets', tool + offsets, False, 1.0),
             ('MAP geometry', 'auto', False, 1.0), ('MAP + compliance', 'auto', True, 1.0),
             ('automatic choice', 'auto', True, 'auto')]
    out = []
    for label, free, with_c, scale in cases:
        dd = dict(d, free=free, prior_scale=scale)
        if with_c:
            dd['compliance'] = comp
        model = model_from_dict(dd, 'tiago')
        t0 = time.perf_counter()
        res = calibrate(model, qt, values=pt)
        took = time.perf_counter() - t0
        cal = res.calibrated
        et, ev, pred = _point_errors(res, qt, pt, qv, pv)
        cv, pred_cv = _crossval(res, pred)
        row = {'label': label, 'cv': cv.rms_mm, 'pred_cv': pred_cv,
               'estimated': len(res.ident.estimated),
               'held': len(res.ident.held), 'train': norm_rmse(et[res.used]),
               'valid': norm_rmse(ev), 'axis': np.sqrt(np.mean(ev ** 2, axis=0)),
               'max': float(np.max(np.linalg.norm(ev, axis=1))), 'pred': pred,
               'chi2_dof': res.fit.chi2_dof, 'floor': res.fit.floor_mm,
               'rejected': [r.index for r in res.rejected], 'time': took,
               'selection': res.selection, 'compliance': {
                   n: (cal.get(n), res.std.get(n)) for n in cal.compliance_names}}
        row['urdf'] = exported(model, res, qt, pt, None, lambda m: norm_rmse(
            measurement_of(m).predict(m, qv) - pv))
        out.append(row)
        print(f'{label:<20} {row["estimated"]:>4} {row["train"]:>7.2f} {row["valid"]:>7.2f}  '
              + ' '.join(f'{x:.2f}' for x in row['axis'])
              + f'  {row["max"]:>6.2f} {pred:>7.2f} {pred / row["valid"]:>6.2f}'
              f' {row["chi2_dof"]:>7.1f} {row["floor"]:>6.2f}  {cv.rms_mm:>6.2f} '
              f'{pred_cv:>6.2f} {pred_cv / row["valid"]:>5.2f}  {row["rejected"]}  {took:.1f} s',
              flush=True)
    return out


def distance_rows(d: dict, comp: dict, train, valid, frame) -> list[dict]:
    """Fit the distances to fixed points of the mocap frame (three stations, and one)."""
    qt, pt = train
    qv, pv = valid
    R, T = frame
    c = pt.mean(axis=0)
    points = {'C': c, 'X': c + [300.0, 0.0, 0.0], 'Y': c + [0.0, 300.0, 0.0]}
    out = []
    for stations in (['C', 'X', 'Y'], ['C']):
        # each station's position in the robot's base frame, from the registration
        base = {s: R.T @ (points[s] - T) for s in stations}
        dd = dict(d)
        dd['measurement'] = {'type': 'distance', 'sigma_mm': SIGMA_MM}
        if len(stations) == 1:
            dd['pivot'] = dict(zip('xyz', map(float, base['C'])))
        else:
            dd['setups'] = [{'name': s, 'pivot': dict(zip('xyz', map(float, base[s])))}
                            for s in stations]

        def table(q, p):
            S = np.repeat(np.arange(len(stations)), len(q))
            m = np.concatenate([np.linalg.norm(p - points[s], axis=1) for s in stations])
            return np.tile(q, (len(stations), 1)), S, m

        Qt, St, Mt = table(qt, pt)
        Qv, Sv, Mv = table(qv, pv)
        for label, with_c, scale in (('MAP geometry', False, 1.0),
                                     ('MAP + compliance', True, 1.0),
                                     ('automatic choice', True, 'auto')):
            m = dict(dd, free='auto', prior_scale=scale)
            if with_c:
                m['compliance'] = comp
            model = model_from_dict(m, 'tiago_distance')
            t0 = time.perf_counter()
            setup = St if len(stations) > 1 else None
            res = calibrate(model, Qt, setup=setup, values=Mt)
            took = time.perf_counter() - t0
            cal = res.calibrated
            kind = measurement_of(cal)
            sv = Sv if len(stations) > 1 else None
            rv = kind.predict(cal, Qv, sv)[:, 0] - Mv
            rt = kind.predict(cal, Qt, setup)[:, 0] - Mt
            pred = float(np.sqrt(np.mean(predicted_residuals(res, Qv, sv) ** 2)))
            cv, pred_cv = _crossval(res, pred)
            valid_rms = float(np.sqrt(np.mean(rv ** 2)))
            row = {'label': f'{len(stations)} station{"s" if len(stations) > 1 else ""}, '
                            f'{label}', 'estimated': len(res.ident.estimated),
                   'train': float(np.sqrt(np.mean(rt[res.used] ** 2))), 'valid': valid_rms,
                   'max': float(np.max(np.abs(rv))), 'pred': pred,
                   'chi2_dof': res.fit.chi2_dof, 'floor': res.fit.floor_mm, 'time': took,
                   'rejected': len(res.rejected), 'selection': res.selection}
            row['urdf'] = exported(model, res, Qt, Mt, setup, lambda m: float(np.sqrt(np.mean(
                (measurement_of(m).predict(m, Qv, sv)[:, 0] - Mv) ** 2))))
            out.append(row)
            print(f'{row["label"]:<36} {row["estimated"]:>4} {row["train"]:>7.2f} '
                  f'{valid_rms:>7.2f} {row["max"]:>6.2f} {pred:>7.2f} {pred / valid_rms:>6.2f} '
                  f'{row["chi2_dof"]:>7.1f} {row["floor"]:>6.2f} {row["rejected"]:>3}  '
                  f'{cv.rms_mm:>6.2f} {pred_cv:>6.2f} {pred_cv / valid_rms:>5.2f}  '
                  f'{took:.1f} s', flush=True)
    return out


HILTI_URDF, HILTI_DATA = 'trailblazer.urdf', 'flat.yaml'
HILTI_BASE, HILTI_TIP = 'base_link', 'tool_link'
HILTI_PRISM = (1.018, -100.910, 335.656)        # mm in tool_link (the URDF's prism_calib)
HILTI_SIGMA_MM = 0.75
HILTI_TRAIN, HILTI_JUDGE = (1.98, 3.22, 3.87), (2.72, 3.67)
# the column bends under the arm: its measured joint, the joint at its top (the bend acts
# from that joint's parent link, the column's tip, on)
HILTI_BENDING = {'joint': 'column_prismatic_joint', 'at': 'column_tip_to_tip_mount'}
# the README's independent reference fit (norm RMSE mm): (estimated, train, held out)
HILTI_REFERENCE = {'registration only': (9, 9.42, 8.41), '+ joint offsets': (14, 7.84, 6.87),
                   'per-joint origins': (29, 3.84, 2.91), 'MAP 1 mm / 0.2 deg': (51, 3.85, 2.92)}
HILTI_ATTRIBUTION = ('data: Hilti-Research/construction_robot_stationing_datasets (CC BY-NC-SA '
                     '3.0), Kindle et al., IEEE RA-L 10(1):288-295, 2025')


def hilti_read(path: Path, joint_names: list[str]):
    """
    Return {column height: (q (N, J) in rad and m, prism (N, 3) in mm)} of flat.yaml.

    Every solution space and both roles (stationing and evaluation measurements).
    """
    import yaml
    loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
    data = yaml.load((path / HILTI_DATA).read_text(), Loader=loader)
    names = list(data['joint_names'])
    if sorted(names) != sorted(joint_names):
        raise SystemExit(f'bench_real: {path / HILTI_DATA} joints {names} are not the '
                         f'model\'s {joint_names}')
    order = [names.index(n) for n in joint_names]
    out = {}
    for h, col in data['column_heights'].items():
        q, p = [], []
        for space in col['solution_spaces'].values():
            for role in ('stationing_measurements', 'evaluation_measurements'):
                for r in space.get(role) or ():
                    q.append(np.asarray(r['joint_states'], dtype=float)[order])
                    p.append(np.asarray(r['prism_position'], dtype=float) * 1000.0)
        out[round(float(h), 2)] = (np.array(q), np.array(p))
    return out


def hilti_approach(path: Path, joint_names: list[str]) -> dict:
    """
    Return {column height: approach signs (N, J)} in :func:`hilti_read`'s pose order.

    The direction each joint last moved into each pose, from the recorded order (the
    entries' ``time``) within one column height; the first pose of a height 0 (not known).
    """
    import yaml
    from rvcal_ros.model.robot import approach_signs
    loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
    data = yaml.load((path / HILTI_DATA).read_text(), Loader=loader)
    order = [list(data['joint_names']).index(n) for n in joint_names]
    out = {}
    for h, col in data['column_heights'].items():
        q, t = [], []
        for space in col['solution_spaces'].values():
            for role in ('stationing_measurements', 'evaluation_measurements'):
                for r in space.get(role) or ():
                    q.append(np.asarray(r['joint_states'], dtype=float)[order])
                    t.append(float(r['time']))
        q, seq = np.array(q), np.argsort(t, kind='stable')
        s = np.empty_like(q)
        s[seq] = approach_signs(q[seq])
        out[round(float(h), 2)] = s
    return out


def hilti_dict(path: Path) -> dict:
    """Return the column robot's point model, its URDF imported as drawn."""
    src = path / HILTI_URDF
    doc = parse_urdf(src.read_bytes(), str(src))
    d = model_dict_from_urdf(doc, HILTI_BASE, HILTI_TIP, ','.join(map(str, HILTI_PRISM)),
                             '0,0,0', 1.0, name='trailblazer')
    for k in ('pivot', 'bar_length', 'uncertainty'):
        d.pop(k)
    d['measurement'] = {'type': 'point', 'sigma_mm': HILTI_SIGMA_MM, 'frame': 'auto'}
    return d


def hilti_cases(model) -> list[tuple]:
    """Return the model rows: (label, free, prior scale, uncertainty)."""
    from rvcal_ros.model.layout import LENGTH
    tool = ['tool.x', 'tool.y', 'tool.z']
    offsets = [f'{j.name}.{j.offset_field}' for j in model.moving]
    joint = [p.name for p in model.layout if p.group == 'joint']
    unc = {n: (1.0 if model.layout.kind_of(n) == LENGTH else 0.2) for n in joint}
    return [('registration only', tool, 1.0, {}), ('+ joint offsets', tool + offsets, 1.0, {}),
            ('per-joint origins', 'auto', 1e6, {}), ('MAP 1 mm / 0.2 deg', 'auto', 1.0, unc),
            ('origins + bending', 'auto', 1e6, {}), ('MAP + bending', 'auto', 1.0, unc),
            ('automatic choice', 'auto', 'auto', unc),
            ('origins + compliance', 'auto', 1e6, {}), ('origins + backlash', 'auto', 1e6, {}),
            ('origins + bend+compl', 'auto', 1e6, {}), ('origins + bend+backl', 'auto', 1e6, {}),
            ('origins + bend+com+bkl', 'auto', 1e6, {}),
            ('auto: compliance', 'auto', 'auto', unc), ('auto: backlash', 'auto', 'auto', unc),
            ('auto: bend+compl', 'auto', 'auto', unc), ('auto: bend+backl', 'auto', 'auto', unc),
            ('auto: bend+com+bkl', 'auto', 'auto', unc),
            ('origins + bend+com+app', 'auto', 1e6, {}),
            ('auto: bend+com+app', 'auto', 'auto', unc)]


def hilti_blocks(label: str, scale, bodies: dict, arm: list[str]) -> dict:
    """
    Return the floor's model blocks a row's label names (see the module's text).

    ``bend``/``bending``: column_bending; ``compl``: a compliance of the arm's joints 1-4 (the
    column's own aliases its offset: a vertical column always carries the same weight);
    ``backl``/``bkl``: a backlash of the arm's joints 1-4, on the flank its gravity load pushes
    it to; ``app``: that backlash on the flank of each joint's last motion (``sign:
    approach``, the recorded order: :func:`hilti_approach`); the bodies from the URDF's
    inertials (the mimic column stages included).
    """
    out = {}
    if 'bend' in label or (scale == 'auto' and ':' not in label):
        out['column_bending'] = dict(HILTI_BENDING)
    approach = label.endswith('+app')
    comp = 'compl' in label or 'com+' in label
    play = 'backl' in label or 'bkl' in label or approach
    if comp or play:
        out['compliance'] = {'joints': arm if comp else [], 'gravity': [0.0, 0.0, -9.81],
                             'bodies': bodies}
    if play:
        out['backlash'] = {'joints': arm, **({'sign': 'approach'} if approach else {})}
    return out


def hilti_export_check(path: Path, cal, q: np.ndarray) -> float:
    """
    Return how far the exported URDF's prism is from the fitted model's (max, mm).

    ``rvcal export``'s text of the calibrated chain (written in memory, never to the
    project), read by an independent library (pytransform3d), the mimic joints set from
    the export's own ``<mimic>`` tags.
    """
    from lxml import etree
    from pytransform3d.urdf import UrdfTransformManager
    from rvcal_ros.model.urdf import export_urdf
    out = export_urdf(cal, (path / HILTI_URDF).read_bytes(), ball_frame=None,
                      template_source=str(path / HILTI_URDF), as_bytes=True)
    tags = {j.get('name'): (j.find('mimic').get('joint'), float(j.find('mimic').get(
        'multiplier', 1)), float(j.find('mimic').get('offset', 0)))
        for j in etree.fromstring(out).iter('joint') if j.find('mimic') is not None}
    tm = UrdfTransformManager(check=False)
    tm.load_urdf(out.decode())
    E = forward(cal, q, jacobians=False).E
    worst = 0.0
    for row, e in zip(q, E):
        vals = dict(zip(cal.joint_names, row))
        for name, (src, m, o) in tags.items():
            vals[name] = m * vals[src] + o
        for name, v in vals.items():
            tm.set_joint(name, float(v))
        T = tm.get_transform(HILTI_TIP, HILTI_BASE)
        p = (T[:3, :3] @ (cal.tool / 1000.0) + T[:3, 3]) * 1000.0
        worst = max(worst, float(np.max(np.abs(p - e))))
    return worst


def hilti_rows(path: Path) -> list[dict]:
    """Fit and judge the column robot on the README's split (see the module's text)."""
    from rvcal_ros.errors import CalibrationError
    from rvcal_ros.estimation.calibrate import Options
    d = hilti_dict(path)
    model = model_from_dict(d, 'trailblazer')
    sets = hilti_read(path, model.joint_names)
    qt = np.concatenate([sets[h][0] for h in HILTI_TRAIN])
    pt = np.concatenate([sets[h][1] for h in HILTI_TRAIN])
    qv = np.concatenate([sets[h][0] for h in HILTI_JUDGE])
    pv = np.concatenate([sets[h][1] for h in HILTI_JUDGE])
    signs = hilti_approach(path, model.joint_names)
    q_all = np.concatenate([qt, qv])
    s_all = np.concatenate([signs[h] for h in HILTI_TRAIN + HILTI_JUDGE])
    n_mimic = sum(cj.mimic is not None for cj in model.chain)
    print(f'\ncolumn robot ({HILTI_ATTRIBUTION}; read from {path})')
    print(f'{HILTI_URDF} as drawn: {model.n_joints} measured joints, {n_mimic} mimic, '
          f'{len(model.free)} parameters; train {len(qt)} poses (column '
          f'{"/".join(map(str, HILTI_TRAIN))} m), judged {len(qv)} (column '
          f'{"/".join(map(str, HILTI_JUDGE))} m), nothing re-estimated')
    print(f'{"model":<22} {"fit":<9} {"est":>4} {"train":>7} {"held":>7}  {"x y z (held)":<14}  '
          f'{"max":>6} {"pred":>7} {"p/r":>6} {"chi2/dof":>8} {"floor":>6} {"rej":>4} time')
    out = []
    from rvcal_ros.model.urdf import chain_bodies, chain_of
    doc = parse_urdf((path / HILTI_URDF).read_bytes(), str(path / HILTI_URDF))
    bodies = chain_bodies(doc, chain_of(doc, HILTI_BASE, HILTI_TIP))
    # the arm's joints 1-4: joint 6 carries the prism's holder along its own axis, no
    # torque; joint 5's is a few N m and nearly constant (its compliance took its offset's
    # place: 10-18 +- 6 deg/(N m), tens of degrees)
    arm = [j for j in model.joint_names if j.startswith('dsr_')][:4]
    only = os.environ.get('BENCH_HILTI_ROWS')      # a comma-separated subset of labels
    for label, free, scale, unc in hilti_cases(model):
        if only and label not in only.split(','):
            continue
        dd = dict(d, free=free, prior_scale=scale, uncertainty=unc)
        dd.update(hilti_blocks(label, scale, bodies, arm))
        m = model_from_dict(dd, 'trailblazer')
        if m.compliance is not None and m.compliance.sign == 'approach':
            m = with_approach(m, q_all, s_all)     # known for the judged poses too: the motion
        for robust in (True, False):
            t0 = time.perf_counter()
            try:
                res = calibrate(m, qt, Options(robust=robust), values=pt)
            except CalibrationError as e:          # what rvcal calibrate refuses
                print(f'{label:<22} {"robust" if robust else "no-robust":<9} refused: {e}')
                continue
            took = time.perf_counter() - t0
            cal = res.calibrated
            et, ev, pred = _point_errors(res, qt, pt, qv, pv)
            row = {'label': label, 'robust': robust, 'estimated': len(res.ident.estimated),
                   'train': norm_rmse(et[res.used]), 'valid': norm_rmse(ev),
                   'axis': np.sqrt(np.mean(ev ** 2, axis=0)),
                   'max': float(np.max(np.linalg.norm(ev, axis=1))), 'pred': pred,
                   'chi2_dof': res.fit.chi2_dof, 'floor': res.fit.floor_mm,
                   'rejected': len(res.rejected), 'time': took}
            plain = cal.bending is None and cal.compliance is None
            row['export_mm'] = hilti_export_check(path, cal, qv) if plain else None
            row['urdf'] = exported(m, res, qt, pt, None, lambda mm: norm_rmse(
                measurement_of(mm).predict(mm, qv) - pv)) if not plain else None
            row['blocks'] = {n: (cal.get(n), res.std.get(n)) for n in cal.compliance_names
                             if not n.endswith('.bending')}
            row['bending'] = (cal.get(cal.bending.param), res.std.get(cal.bending.param)) \
                if cal.bending is not None else None
            row['selection'] = res.selection
            out.append(row)
            print(f'{label:<22} {"robust" if robust else "no-robust":<9} '
                  f'{row["estimated"]:>4} {row["train"]:>7.2f} {row["valid"]:>7.2f}  '
                  + ' '.join(f'{x:.2f}' for x in row['axis'])
                  + f'  {row["max"]:>6.2f} {pred:>7.2f} {pred / row["valid"]:>6.2f}'
                  f' {row["chi2_dof"]:>8.1f} {row["floor"]:>6.2f} {row["rejected"]:>4} '
                  f'{took:.1f} s', flush=True)
            if robust:          # what the outlier test flagged: misfit kept, or rejected
                for g in res.outliers.get('misfit') or []:
                    print(f'    {misfit_line(g)}')
                if together_line(res.outliers):
                    print(f'    {together_line(res.outliers)}')
                if decision_line(res.outliers):
                    print(f'    {decision_line(res.outliers)}')
    for r in out:
        if r['bending'] is not None:
            v, sd = r['bending']
            print(f'  {r["label"]} ({"robust" if r["robust"] else "no-robust"}): column bending '
                  f'{v:.4g}' + (f' +- {sd:.2g}' if sd else '') + ' deg/m^2'
                  + (f'; chose {r["selection"]["chosen"]}' if r['selection'] and
                     r['selection'].get('chosen') and not r.get('blocks') else ''))
        if r.get('blocks'):
            print(f'  {r["label"]} ({"robust" if r["robust"] else "no-robust"}): '
                  + ', '.join(f'{n.replace("dsr_joint", "j")} {v:.3g}'
                              + (f'+-{sd:.1g}' if sd else '')
                              for n, (v, sd) in r['blocks'].items())
                  + ' (compliance deg/(N m), backlash deg)'
                  + (f'; chose {r["selection"]["chosen"]}' if r['selection'] and
                     r['selection'].get('chosen') else ''))
            cands = (r['selection'] or {}).get('candidates') or []
            for flag in (False, True):
                cv = [c['cv_rms_mm'] for c in cands if c['compliance'] is flag]
                if cv:
                    print(f'    10-fold CV RMS, best {"with" if flag else "without"} the '
                          f'blocks: {min(cv):.2f} mm')
        if r['bending'] is not None or r.get('blocks'):
            if r['urdf']:
                print(f'    exported URDF (no bending: the geometry-only fit) held out '
                      f'{r["urdf"][1]:.2f} mm, the fit\'s geometry alone {r["urdf"][0]:.2f} mm')
    for robust in (True, False):      # the block sets, chosen by the same CV's RMS
        cv = [(round(min(c['cv_rms_mm'] for c in r['selection']['candidates']), 2),
               r['estimated'], r) for r in out if r['robust'] is robust and r['selection']
              and r['selection'].get('candidates')]
        if cv:
            best = min(cv, key=lambda x: x[:2])
            print(f'CV choice among the block sets ({"robust" if robust else "no-robust"}): '
                  f'{best[2]["label"]} (10-fold CV RMS {best[0]:.2f} mm; held out '
                  f'{best[2]["valid"]:.2f} mm); others ' + ', '.join(
                      f'{r["label"]} {c:.2f}' for c, _, r in cv if r is not best[2]))
    checked = [r['export_mm'] for r in out if r['export_mm'] is not None]
    if checked:
        print(f'exported URDF (the template\'s text, mimic tags kept) read by pytransform3d, '
              f'against the fitted model (rows without bending): max {max(checked):.1e} mm')
    print('reference (README, independent numpy/scipy fit; estimated, train, held out mm): '
          + '; '.join(f'{k} {a} {b:.2f} / {c:.2f}' for k, (a, b, c) in HILTI_REFERENCE.items()))
    return out


# ----- the column robot moved: a calibration judged at other placements (issue 21) -------
# the publication's stationing points (doosan_cmd, m): a square, and the dataset example's
# default, a cross; the solution spaces it uses (4: the arm upside down, left out)
PLACEMENT_PATTERNS = {
    'square': ((0.1, 0.15, 0.48), (0.1, -0.15, 0.48), (0.4, 0.15, 0.48), (0.4, -0.15, 0.48)),
    'cross': ((0.25, 0.15, 0.48), (0.25, -0.15, 0.48), (0.4, 0.0, 0.48), (0.1, 0.0, 0.48))}
PLACEMENT_SPACES = (0, 7)
PLACEMENT_REFERENCE_MM = 5.26      # the README's reference over the six other placements
# the model rows judged at other placements (labels of hilti_cases), and the gravity modes
PLACEMENT_ROWS = ('per-joint origins', 'MAP 1 mm / 0.2 deg', 'origins + bending',
                  'origins + compliance', 'origins + bend+compl', 'MAP + bending')
GRAVITY_MODES = ('fixed', 'frame', 'accel')


def placement_files(path: Path, extra: list[Path]) -> list[Path]:
    """Return the placement files: every other ``*.yaml`` of the folder, then ``extra``."""
    out = sorted(f for f in path.glob('*.yaml') if f.name != HILTI_DATA)
    for p in extra:
        out += sorted(p.glob('*.yaml')) if p.is_dir() else [p]
    return out


def placement_read(file: Path, joint_names: list[str]) -> list[dict]:
    """
    Return a placement file's stations (flat.yaml's schema).

    One per column height and solution space of PLACEMENT_SPACES, each {height, space, the
    stationing and the evaluation points: q (N, J), prism (N, 3) mm, cmd (N, 3) m, accel
    (N, 3) m/s^2}.
    """
    import yaml
    loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
    data = yaml.load(file.read_text(), Loader=loader)
    names = list(data['joint_names'])
    if sorted(names) != sorted(joint_names):
        raise SystemExit(f'bench_real: {file} joints {names} are not the model\'s '
                         f'{joint_names}')
    order = [names.index(n) for n in joint_names]
    out = []
    for h, col in data['column_heights'].items():
        for s, space in col['solution_spaces'].items():
            if int(s) not in PLACEMENT_SPACES:
                continue
            st = {'height': round(float(h), 2), 'space': int(s)}
            for role, key in (('stationing_measurements', 'st'),
                              ('evaluation_measurements', 'ev')):
                rs = space.get(role) or []
                st[key] = {
                    'q': np.array([np.asarray(r['joint_states'], float)[order] for r in rs]),
                    'prism': np.array([r['prism_position'] for r in rs], float) * 1000.0,
                    'cmd': np.array([r['doosan_cmd'] for r in rs], float),
                    'accel': np.array([r.get('tilt_sensor_base_accel') or [np.nan] * 3
                                       for r in rs], float)}
            out.append(st)
    return out


def pattern_index(cmd: np.ndarray, pattern: str) -> np.ndarray | None:
    """Return the stationing points whose doosan_cmd are the pattern's, or None if not 4."""
    want = np.array(PLACEMENT_PATTERNS[pattern])
    if not len(cmd):
        return None
    idx = [int(np.argmin(np.linalg.norm(cmd - w, axis=1))) for w in want]
    ok = all(np.linalg.norm(cmd[i] - w) < 1e-6 for i, w in zip(idx, want))
    return np.array(idx) if ok and len(set(idx)) == 4 else None


def accel_mount(cal, accel: np.ndarray) -> np.ndarray:
    """
    Return the rotation (base <- accelerometer) of the base accelerometer.

    The least rotation that turns the mean reading's down onto the calibration's gravity
    (the turn about gravity is not seen).
    """
    from rvcal_ros.estimation.register import model_gravity
    a = -np.nanmean(accel, axis=0)
    a = a / np.linalg.norm(a)
    g = model_gravity(cal)
    g = np.array([0.0, 0.0, -1.0]) if g is None else g / np.linalg.norm(g)
    v, c = np.cross(a, g), float(np.dot(a, g))
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def placement_judge(cal, stations: list[dict], pattern: str, gravity: str,
                    mount=None, res=None) -> dict | None:
    """
    Judge one placement, the frame re-registered per station.

    Per station the frame re-registered on the pattern's four
    stationing points (:func:`rvcal_ros.estimation.register.register`, what ``rvcal verify
    --register role=stationing --register-per station`` runs), the evaluation points
    predicted and compared in the total station's frame. ``gravity``: fixed (the model's),
    frame (following the registered frame: the total station is levelled) or accel (the
    base accelerometer's mean on the stationing points, through ``mount``). ``res``: the
    calibration's result (``cal`` its calibrated model): each station registered as ``rvcal
    verify`` does too (the calibration's weights) and its registered prediction
    (:func:`rvcal_ros.estimation.register.registered_parts`) against what that
    registration realises.
    Return {errors (N, 3) mm, stations used, skipped, tilt deg per station, and with
    ``res`` verify: {errors, parts {name: (N,) mm^2}}} or None.
    """
    from rvcal_ros.estimation.register import PARTS, register, registered_parts
    errs, tilts, skipped = [], [], 0
    verr, vparts = [], {k: [] for k in PARTS}
    kind = measurement_of(cal)
    for st in stations:
        idx = pattern_index(st['st']['cmd'], pattern)
        if idx is None or not len(st['ev']['q']):
            skipped += 1
            continue
        g = None
        if gravity == 'frame':
            g = 'frame'
        elif gravity == 'accel':
            a = st['st']['accel'][idx]
            if mount is None or not np.all(np.isfinite(a)):
                return None
            down = mount @ (-np.mean(a, axis=0))
            g = down / np.linalg.norm(down) * 9.81
        try:
            reg = register(cal, st['st']['q'][idx], values=st['st']['prism'][idx], gravity=g)
        except ValueError as e:                   # what rvcal verify refuses: said, skipped
            print(f'    station {st["height"]} m / {st["space"]}: {e}', file=sys.stderr)
            skipped += 1
            continue
        e = kind.predict(reg.model, st['ev']['q']) - st['ev']['prism']
        errs.append(e)
        if res is not None:
            w = register(cal, st['st']['q'][idx], values=st['st']['prism'][idx],
                         weights=res.estimator.weights, gravity=g)
            verr.append(kind.predict(w.model, st['ev']['q']) - st['ev']['prism'])
            got = registered_parts(res, w, st['st']['q'][idx], None, st['ev']['q'])
            for k in PARTS:
                vparts[k].append(got[k])
        from rvcal_ros.measurement.point import sensor_frame
        R, _, _ = sensor_frame(reg.model.vector, reg.model.layout.frame)
        tilts.append(float(np.degrees(np.arccos(np.clip(R[2, 2], -1, 1)))))
    if not errs:
        return None
    out = {'errors': np.concatenate(errs), 'stations': len(errs), 'skipped': skipped,
           'tilt': tilts}
    if verr:
        out['verify'] = {'errors': np.concatenate(verr),
                         'parts': {k: np.concatenate(v) for k, v in vparts.items()}}
    return out


def placement_line(label: str, pattern: str, name: str, modes: dict) -> str:
    """Return one printed line: a placement's figures per gravity mode."""
    r0 = next(iter(modes.values()))
    text = (f'{label:<22} {pattern:<6} {name:<18} {r0["stations"]:>2} st {len(r0["errors"]):>4} '
            f'pts tilt {np.mean(r0["tilt"]):4.2f} deg')
    for mode in GRAVITY_MODES:
        if mode in modes:
            f = placement_figures(modes[mode]['errors'])
            text += f' | {mode} {f[0]:5.2f} {f[1]:5.2f} {f[2]:5.2f}'
            v = modes[mode].get('verify')
            if v is not None:
                text += ' ' + placement_prediction(v)
    return text


def pool_verify(judged: list[dict]) -> dict | None:
    """Return the registered verifies of several placements together (or None)."""
    vs = [r.get('verify') for r in judged]
    if not vs or any(v is None for v in vs):
        return None
    return {'errors': np.concatenate([v['errors'] for v in vs]),
            'parts': {k: np.concatenate([v['parts'][k] for v in vs]) for k in vs[0]['parts']}}


def placement_prediction(v: dict) -> str:
    """
    Return ``pred P real R (cal/reg/rows A/B/C)``: a registered verify's prediction.

    RMS mm over the judged points: predicted, realised (registered with the
    calibration's weights, as ``rvcal verify``), and the prediction's parts.
    """
    from rvcal_ros.estimation.register import PARTS
    p = {k: math.sqrt(float(np.mean(v['parts'][k]))) for k in PARTS}
    pred = math.sqrt(sum(x * x for x in p.values()))
    return (f'pred {pred:5.2f} real {norm_rmse(v["errors"]):5.2f} (cal/reg/rows '
            + '/'.join(f'{p[k]:.2f}' for k in PARTS) + ')')


def placement_figures(e: np.ndarray) -> tuple[float, float, float]:
    """Return (norm RMSE, r95 horizontal, r95 |z|) mm of errors (N, 3) in a levelled frame."""
    return (norm_rmse(e), float(np.percentile(np.linalg.norm(e[:, :2], axis=1), 95)),
            float(np.percentile(np.abs(e[:, 2]), 95)))


def gravity_calibrate(m, q, p, Options):
    """
    Calibrate with the gravity following the fitted frame (a levelled total station).

    :func:`rvcal_ros.estimation.register.levelled` (what ``rvcal calibrate
    --gravity-from-frame`` runs), then the fit of the levelled model.
    """
    from rvcal_ros.estimation.register import levelled
    return calibrate(levelled(m, q, Options(), values=p)[0], q, Options(), values=p)


def placement_rows(path: Path, extra: list[Path]) -> list[dict]:
    """
    Judge the calibration made on flat.yaml at the other placements (see the module's text).

    Calibrated on every flat.yaml station (as the reference: one calibration per
    placement, judged at the others); flat itself is judged as a placement too, both with
    that calibration (its own poses: not held out) and with the README's training split
    judged on the held-out heights' stations.
    """
    from rvcal_ros.estimation.calibrate import Options
    from rvcal_ros.model.urdf import chain_bodies, chain_of
    d = hilti_dict(path)
    model = model_from_dict(d, 'trailblazer')
    sets = hilti_read(path, model.joint_names)
    q = np.concatenate([sets[h][0] for h in sets])
    p = np.concatenate([sets[h][1] for h in sets])
    qt = np.concatenate([sets[h][0] for h in HILTI_TRAIN])
    pt = np.concatenate([sets[h][1] for h in HILTI_TRAIN])
    files = placement_files(path, extra)
    flat = placement_read(path / HILTI_DATA, model.joint_names)
    placed = [(f.stem, placement_read(f, model.joint_names)) for f in files]
    flat_accel = np.concatenate([st[k]['accel'] for st in flat for k in ('st', 'ev')])
    print(f'\ncolumn robot moved ({HILTI_ATTRIBUTION}): calibrated on all {len(q)} poses of '
          f'{HILTI_DATA}; per station (column height x solution space '
          f'{"/".join(map(str, PLACEMENT_SPACES))}) the frame re-registered on 4 stationing '
          f'points (square; cross), the evaluation points judged; placements: '
          + (', '.join(n for n, _ in placed) or 'none besides flat'))
    print('norm RMSE / r95 xy / r95 z mm (levelled frame); gravity: fixed (the model\'s, '
          'base -z), frame (from each registered frame), accel (the base accelerometer)')
    doc = parse_urdf((path / HILTI_URDF).read_bytes(), str(path / HILTI_URDF))
    bodies = chain_bodies(doc, chain_of(doc, HILTI_BASE, HILTI_TIP))
    arm = [j for j in model.joint_names if j.startswith('dsr_')][:4]
    cases = {c[0]: c for c in hilti_cases(model)}
    only = os.environ.get('BENCH_PLACEMENT_ROWS')
    labels = ['uncalibrated URDF'] + ([r for r in cases if r in only.split(',')] if only
                                      else list(PLACEMENT_ROWS))
    out = []
    for label in labels:
        t0 = time.perf_counter()
        if label == 'uncalibrated URDF':
            cals = {'fixed': model, 'frame': model}
            train = {'fixed': model, 'frame': model}
        else:
            _, free, scale, unc = cases[label]
            dd = dict(d, free=free, prior_scale=scale, uncertainty=unc)
            dd.update(hilti_blocks(label, scale, bodies, arm))
            m = model_from_dict(dd, 'trailblazer')
            # the results (a registered verify's prediction needs them), or the model
            cals = {'fixed': calibrate(m, q, Options(), values=p)}
            train = {'fixed': calibrate(m, qt, Options(), values=pt)}
            blocks = m.compliance is not None or m.bending is not None
            cals['frame'] = (gravity_calibrate(m, q, p, Options) if blocks
                             else cals['fixed'])
            train['frame'] = (gravity_calibrate(m, qt, pt, Options) if blocks
                              else train['fixed'])
        took = time.perf_counter() - t0
        mount = accel_mount(getattr(cals['frame'], 'calibrated', cals['frame']),
                            flat_accel) if np.all(np.isfinite(flat_accel)) else None
        for pattern in PLACEMENT_PATTERNS:
            judged = [('flat (own poses)', flat, cals), ('flat held out', [
                st for st in flat if st['height'] in HILTI_JUDGE], train)] + [
                (n, s, cals) for n, s in placed]
            for name, stations, cc in judged:
                cell = {'label': label, 'pattern': pattern, 'file': name, 'modes': {}}
                for mode in GRAVITY_MODES:
                    fit = cc['fixed' if mode == 'fixed' else 'frame']
                    cal = getattr(fit, 'calibrated', fit)
                    if mode != 'fixed' and cal.compliance is None and cal.bending is None:
                        continue
                    r = placement_judge(cal, stations, pattern, mode,
                                        mount if mode == 'accel' else None,
                                        fit if fit is not cal else None)
                    if r is not None:
                        cell['modes'][mode] = r
                if cell['modes']:
                    out.append(cell)
                    print(placement_line(label, pattern, name, cell['modes']))
            pooled = {}
            for c in out:
                if c['label'] == label and c['pattern'] == pattern and \
                        not c['file'].startswith('flat'):
                    for mode, r in c['modes'].items():
                        pooled.setdefault(mode, []).append(r)
            if pooled:
                print(placement_line(label, pattern, 'other placements', {
                    mode: {'errors': np.concatenate([r['errors'] for r in rs]),
                           'stations': sum(r['stations'] for r in rs), 'tilt': sum(
                               (r['tilt'] for r in rs), []), 'verify': pool_verify(rs)}
                    for mode, rs in pooled.items()}))
        print(f'{label:<22} calibrations {took:.1f} s', flush=True)
    return out


# synthetic placements (--synthetic-placements DIR): the base's tilt (roll, pitch deg) in a
# levelled frame, one per file, named after what the README says of the real ones
SYNTHETIC_TILTS = {'synthetic_backward': (0.0, 3.0), 'synthetic_backward_right': (2.0, 2.0),
                   'synthetic_strongly_backward': (0.0, 6.0),
                   'synthetic_backward_left': (-2.5, 2.5)}
SYNTHETIC_TRUTH = 'origins + bend+compl'


def synthetic_placements(path: Path, out_dir: Path, seed: int = 0,
                         noise_mm: float = HILTI_SIGMA_MM) -> list[Path]:
    """
    Write synthetic placement files (flat.yaml's schema) to ``out_dir``, never the project.

    flat.yaml's joint states; the prism re-simulated from the SYNTHETIC_TRUTH row
    calibrated on flat (its gravity following its frame) with the base tilted as
    SYNTHETIC_TILTS says (the gravity in the base turned with it) and the total station
    re-stationed per station (a new yaw and place), plus ``noise_mm`` per axis (the
    datasheet's 0.75 mm);
    the base accelerometer reads the tilted gravity through flat's mount (0.003 m/s^2).
    """
    import yaml
    from rvcal_ros.estimation.calibrate import Options
    from rvcal_ros.estimation.register import with_gravity
    from rvcal_ros.geometry import matrix_to_rpy_deg, rpy_deg_to_matrix
    from rvcal_ros.model.urdf import chain_bodies, chain_of
    if ROOT in out_dir.resolve().parents or out_dir.resolve() == ROOT:
        raise SystemExit(f'bench_real: {out_dir} is inside the project: synthetic placements '
                         'derive from the column data and are never written there')
    d = hilti_dict(path)
    model = model_from_dict(d, 'trailblazer')
    sets = hilti_read(path, model.joint_names)
    q = np.concatenate([sets[h][0] for h in sets])
    p = np.concatenate([sets[h][1] for h in sets])
    doc = parse_urdf((path / HILTI_URDF).read_bytes(), str(path / HILTI_URDF))
    bodies = chain_bodies(doc, chain_of(doc, HILTI_BASE, HILTI_TIP))
    arm = [j for j in model.joint_names if j.startswith('dsr_')][:4]
    _, free, scale, unc = {c[0]: c for c in hilti_cases(model)}[SYNTHETIC_TRUTH]
    dd = dict(d, free=free, prior_scale=scale, uncertainty=unc)
    dd.update(hilti_blocks(SYNTHETIC_TRUTH, scale, bodies, arm))
    truth = gravity_calibrate(model_from_dict(dd, 'trailblazer'), q, p, Options).calibrated
    loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
    data = yaml.load((path / HILTI_DATA).read_text(), Loader=loader)
    names = list(data['joint_names'])
    order = [names.index(n) for n in truth.joint_names]
    flat = placement_read(path / HILTI_DATA, truth.joint_names)
    mount = accel_mount(truth, np.concatenate([st[k]['accel'] for st in flat
                                               for k in ('st', 'ev')]))
    kind = measurement_of(truth)
    rng = np.random.default_rng(seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, (roll, pitch) in SYNTHETIC_TILTS.items():
        new = {'joint_names': names, 'column_heights': {}}
        for h, col in data['column_heights'].items():
            spaces = {}
            for s, space in col['solution_spaces'].items():
                R = rpy_deg_to_matrix(0.0, 0.0, rng.uniform(-180, 180)) @ \
                    rpy_deg_to_matrix(roll, pitch, 0.0)
                t = rng.uniform(-5000, 5000, 3) * np.array([1, 1, 0.2])
                g = R.T @ np.array([0.0, 0.0, -9.81])
                frame = dict(zip(('frame.x', 'frame.y', 'frame.z', 'frame.roll',
                                  'frame.pitch', 'frame.yaw'),
                                 list(t) + list(matrix_to_rpy_deg(R))))
                tm = with_gravity(truth.with_values(frame), g)
                acc = mount.T @ (-g)
                sp = {}
                for role in ('stationing_measurements', 'evaluation_measurements'):
                    rs = []
                    for r in space.get(role) or []:
                        qq = np.asarray(r['joint_states'], float)[order][None]
                        y = kind.predict(tm, qq)[0] + rng.normal(0, noise_mm, 3)
                        rs.append(dict(r, prism_position=[float(x) for x in y / 1000.0],
                                       tilt_sensor_base_accel=[
                                           float(x) for x in acc + rng.normal(0, 0.003, 3)]))
                    sp[role] = rs
                spaces[s] = sp
            new['column_heights'][h] = {'solution_spaces': spaces}
        f = out_dir / f'{name}.yaml'
        f.write_text(yaml.safe_dump(new, sort_keys=False))
        written.append(f)
        print(f'bench_real: wrote {f} (base tilted roll {roll}, pitch {pitch} deg; truth: '
              f'{SYNTHETIC_TRUTH} calibrated on {HILTI_DATA})', file=sys.stderr)
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('path', type=Path, nargs='+',
                    help='the tiago_mocap folder (posture files, URDF) and/or the '
                         'hilti_column folder (flat.yaml, trailblazer.urdf)')
    ap.add_argument('--placements', type=Path, nargs='*', default=[], metavar='FILE|DIR',
                    help='more placement files of flat.yaml\'s schema (or folders of them) to '
                         'judge the column robot\'s flat.yaml calibration at')
    ap.add_argument('--synthetic-placements', type=Path, metavar='DIR',
                    help='write synthetic tilted placements to DIR (outside the project) '
                         'and judge them too')
    ap.add_argument('--synthetic-noise', type=float, default=HILTI_SIGMA_MM, metavar='MM',
                    help='the synthetic placements\' noise per axis (default the datasheet\'s '
                         '0.75 mm; 0: the gravity\'s own effect alone)')
    ap.add_argument('--placements-only', action='store_true',
                    help='the column robot: only the placement judgement, not its model rows')
    args = ap.parse_args(argv)
    for path in args.path:
        if (path / HILTI_DATA).is_file() or (path / HILTI_URDF).is_file():
            for f in (HILTI_DATA, HILTI_URDF):
                if not (path / f).is_file():
                    print(f'bench_real: {path / f} not found', file=sys.stderr)
                    return 2
        else:
            for f in (TRAIN, VALID, URDF):
                if not (path / f).is_file():
                    print(f'bench_real: {path / f} not found', file=sys.stderr)
                    return 2
    for path in args.path:
        if (path / HILTI_DATA).is_file():
            if not args.placements_only:
                hilti_rows(path)
            extra = list(args.placements)
            if args.synthetic_placements is not None:
                extra += synthetic_placements(path, args.synthetic_placements,
                                              noise_mm=args.synthetic_noise)
            placement_rows(path, extra)
        else:
            tiago(path)
    return 0


def tiago(path: Path) -> None:
    """Run the TIAGo rows (see the module's text)."""
    args = argparse.Namespace(path=path)
    print(f'{platform.machine()}, {datetime.date.today()}; data: FIGAROH project examples '
          f'(Apache-2.0), by Thanh Nguyen et al.; URDF: PAL Robotics (CC BY-NC-ND), read from '
          f'{args.path}')
    d = base_dict(args.path)
    comp = d.pop('compliance')
    model = model_from_dict(dict(d, free=['tool.x', 'tool.y', 'tool.z']), 'tiago')
    train = read_postures(args.path / TRAIN, model)
    valid = read_postures(args.path / VALID, model)
    tool, R, T = marker_start(model, *train)
    d['tool'] = dict(zip('xyz', map(float, tool)))
    print(f'marker start in {TIP}: ({tool[0]:.1f}, {tool[1]:.1f}, {tool[2]:.1f}) mm; '
          f'{len(train[0])} training, {len(valid[0])} validation postures')
    print('\npoint (BL marker): norm RMSE mm; predicted = predicted held-out RMSE')
    print(f'{"model":<20} {"est":>4} {"train":>7} {"valid":>7}  {"x y z (valid)":<14}  '
          f'{"max":>6} {"pred":>7} {"p/v":>6} {"chi2/dof":>7} {"floor":>6}  {"cv":>6} '
          f'{"pred*":>6} {"p*/v":>5}  rejected')
    rows = point_rows(d, comp, model.joint_names, train, valid)
    for r in rows:
        if r['selection'] and r['selection'].get('candidates'):
            print(f'  {r["label"]}: chose {r["selection"]["chosen"]}; 10-fold CV RMS '
                  + ', '.join(f'{c["prior_scale"]:g}{"+c" if c["compliance"] else ""} '
                              f'{c["cv_rms_mm"]:.2f}' for c in r['selection']['candidates']))
        if r['compliance']:
            print(f'  {r["label"]}: compliance deg/(N m) '
                  + ', '.join(f'{n.split(".")[0]} {v:.3g}' + (f' +- {s:.2g}' if s else '')
                              for n, (v, s) in r['compliance'].items()))
    urdf_lines(rows)
    print('\nFIGAROH (published, fitted on training; norm RMSE mm): '
          + '; '.join(f'{k} {a:.2f} / {b:.2f}' for k, (a, b) in FIGAROH.items()))
    print('\ndistance to fixed points of the mocap frame: RMS of the distance residuals mm')
    print(f'{"model":<36} {"est":>4} {"train":>7} {"valid":>7} {"max":>6} {"pred":>7} '
          f'{"p/v":>6} {"chi2/dof":>7} {"floor":>6} rej  {"cv":>6} {"pred*":>6} {"p*/v":>5}')
    urdf_lines(distance_rows(d, comp, train, valid, (R, T)))


def urdf_lines(rows: list[dict]) -> None:
    """Print the held-out figure of the exported URDF of each fit with compliance."""
    for r in rows:
        if r.get('urdf'):
            before, now = r['urdf']
            print(f'  {r["label"]}: exported URDF (no compliance) valid {now:.2f} mm, the '
                  f'full fit\'s geometry alone {before:.2f} mm, the full model '
                  f'{r["valid"]:.2f} mm')


if __name__ == '__main__':
    sys.exit(main())
