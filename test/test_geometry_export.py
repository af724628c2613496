"""
What is handed to the robot stands alone: a model with compliance exports its geometry-only fit.

The geometry of a calibration with a compliance block was fitted together with the
compliances and does not stand alone; a URDF (or ur_description's file) carries no
compliance. So ``rvcal calibrate`` also fits the geometry without the block (the result
file's ``geometry_only``), ``rvcal export`` writes that one with both accuracies beside
each other, and ``rvcal verify`` judges it too. Links with a shape but no inertial are
refused by ``import --compliance`` unless ``--massless`` names them.
"""
import re

import numpy as np
import yaml

from rvcal_ros.model import load_model
from rvcal_ros.model.kinematics import forward
from rvcal_ros.output.result import calibrated_urdf
from rvcal_ros.output.result import result_models

from urdf_helpers import IMPORT, UR5E, run_cli

run = run_cli


def _bar_rms(model, q, pivot, bar):
    E = forward(model, q).E
    return float(np.sqrt(np.mean((np.linalg.norm(E - pivot, axis=1) - bar) ** 2)))


def test_export_of_a_bending_model_writes_the_geometry_only_fit(tmp_path, capsys):
    m = tmp_path / 'ur.yaml'
    assert run(['import', str(UR5E), *IMPORT, '--compliance', '--out', str(m)], capsys)[0] == 0
    S, H, truth = tmp_path / 'S.csv', tmp_path / 'H.csv', tmp_path / 'truth.yaml'
    rc, _, err = run(['simulate', '--model', str(m), '--out', str(S), '--poses', '60',
                      '--compliance', '0.005', '--truth-out', str(truth)], capsys)
    assert rc == 0, err
    rc, _, err = run(['simulate', '--model', str(m), '--out', str(H), '--poses', '30',
                      '--seed', '9', '--compliance', '0.005', '--true-model', str(truth)],
                     capsys)
    assert rc == 0, err
    res = tmp_path / 'res.yaml'
    rc, out, err = run(['calibrate', str(S), '--model', str(m), '--out', str(res)], capsys)
    assert rc == 0, err
    assert 'geometry only' in out and 'rvcal compensate' in out
    data = yaml.safe_load(res.read_text())
    geo = data['geometry_only']
    assert 'compliance' not in geo['model'] and geo['accuracy']['distance_rms_mm'] > 0
    # the URDF: the geometry-only fit, both accuracies said, the compensator named
    urdf = tmp_path / 'cal.urdf'
    rc, _, err = run(['export', str(res), '--out', str(urdf)], capsys)
    assert rc == 0, err
    assert 'geometry only' in err and 'rvcal compensate' in err and 'predicted' in err
    assert err.count('predicted') == 2            # the geometry-only fit's and the full model's
    # what the calibrator node publishes from its result: the same geometry-only URDF
    assert calibrated_urdf(data, UR5E.read_text()) == urdf.read_text()
    # read the exported URDF back: its ball frame on the held-out poses
    back = tmp_path / 'back.yaml'
    gm = geo['model']
    pivot = np.array([gm['pivot'][c] for c in 'xyz'])
    rc, _, err = run(['import', str(urdf), '--base', 'base_link', '--tip', 'rvcal_ball',
                      '--ball', '0,0,0', '--pivot', '0,0,0', '--bar', '1',
                      '--out', str(back)], capsys)
    assert rc == 0, err
    q = np.loadtxt(H, delimiter=',', skiprows=1, usecols=range(6), ndmin=2)
    header = H.read_text().splitlines()[0].split(',')
    assert header[:6] == load_model(m).joint_names
    exported = _bar_rms(load_model(back), q, pivot, gm['bar_length'])
    full, _ = result_models(data, 'res')
    alone = _bar_rms(full.with_values({n: 0.0 for n in full.compliance_names}), q,
                     np.array([full.get(f'pivot.{c}') for c in 'xyz']), full.get('bar_length'))
    assert exported < 0.6 * alone, (exported, alone)      # the geometry stands on its own
    # rvcal verify judges the exported geometry beside the full model, the same figure
    v = tmp_path / 'v.yaml'
    rc, out, err = run(['verify', str(res), str(H), '--out', str(v)], capsys)
    assert rc == 0, err
    assert 'the exported file (geometry only' in out
    ver = yaml.safe_load(v.read_text())
    assert abs(ver['all']['geometry_only']['rms_mm'] - exported) < 1e-3
    # re-registered (the pivot re-fitted on 8 poses): the exported geometry judged alike
    rc, out, err = run(['verify', str(res), str(H), '--register', '8', '--out', str(v)],
                       capsys)
    assert rc == 0, err
    reg = yaml.safe_load(v.read_text())['all']
    assert reg['poses'] == 22 and reg['registered']['poses'] == 8
    assert reg['geometry_only']['rms_mm'] > 0 and 'the exported file (geometry only' in out
    # the ur-kinematics file: written (the geometry-only fit), and said so
    kin = tmp_path / 'kin.yaml'
    rc, _, err = run(['export', str(res), '--format', 'ur-kinematics', '--out', str(kin)],
                     capsys)
    assert rc == 0, err
    assert 'geometry only' in err and 'ur-kinematics file carries no compliance' in err
    # the rest: targets planned with the exported file, corrected for the compliance alone
    targets, fixed = tmp_path / 'targets.yaml', tmp_path / 'fixed.yaml'
    names = load_model(m).joint_names
    targets.write_text(yaml.safe_dump([dict(zip(names, [10.0, -80.0, 70.0, -60.0, 80.0, 5.0])),
                                       dict(zip(names, [-40.0, -60.0, 100.0, -90.0, 60.0,
                                                        30.0]))]))
    rc, _, err = run(['compensate', str(res), '--targets', str(targets), '--out', str(fixed),
                      '--against', 'geometry-only'], capsys)
    assert rc == 0, err
    against_geo = float(re.search(r'error ([\d.]+) mm RMS', err).group(1))
    rc, _, err = run(['compensate', str(res), '--targets', str(targets), '--out', str(fixed)],
                     capsys)
    assert rc == 0, err
    assert against_geo < float(re.search(r'error ([\d.]+) mm RMS', err).group(1))
    # a result file without the geometry-only fit (an older rvcal's): refused, saying why
    del data['geometry_only']
    old = tmp_path / 'old.yaml'
    old.write_text(yaml.safe_dump(data))
    rc, _, err = run(['export', str(old), '--out', str(tmp_path / 'x.urdf')], capsys)
    assert rc == 2 and 'compliance block' in err and 'calibrate again' in err
    assert not (tmp_path / 'x.urdf').exists()


def test_import_compliance_refuses_links_with_a_shape_but_no_inertial(tmp_path, capsys):
    text = UR5E.read_text()
    for link in ('wrist_2_link', 'wrist_3_link'):
        text = re.sub(r'(<link name="%s">.*?)<inertial>.*?</inertial>' % link, r'\1', text,
                      flags=re.S)
    src = tmp_path / 'no_inertials.urdf'
    src.write_text(text)
    out = tmp_path / 'm.yaml'
    rc, _, err = run(['import', str(src), *IMPORT, '--compliance', '--out', str(out)], capsys)
    assert rc == 2 and not out.exists()
    assert 'wrist_2_link, wrist_3_link' in err and '--massless wrist_2_link,wrist_3_link' in err
    assert len(err.strip().splitlines()) == 1
    rc, _, err = run(['import', str(src), *IMPORT, '--compliance', '--massless',
                      'wrist_2_link,wrist_3_link', '--out', str(out)], capsys)
    assert rc == 0, err
    assert 'massless as --massless says: wrist_2_link, wrist_3_link' in err
    assert 'massless frames (no inertial, no shape): flange, tool0' in err
    rc, _, err = run(['import', str(src), *IMPORT, '--compliance', '--massless', 'nope',
                      '--out', str(tmp_path / 'n.yaml')], capsys)
    assert rc == 2 and "no link 'nope'" in err
