"""
A marker or reflector whose place on the tool nobody measured (``--ball 0,0,0``) calibrates.

The start of a point instrument estimates the measured point with the sensor frame (the
registration alternated with the point's linear least squares), and an instrument
parameter the data pin down is not refused as an implausible change.
"""
import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main
from rvcal_ros.model import load_model
from rvcal_ros.model.kinematics import forward
from rvcal_ros.model.urdf import model_from_urdf

from conftest import ROOT

UR5E = ROOT / 'config' / 'ur5e.urdf'
CHAIN = ['--base', 'base_link', '--tip', 'tool0']


def run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize('measure,extra,true_ball', [
    ('point', [], '60,-20,90'),
    ('distance', ['--pivot', '500,-200,80'], '0,0,100')])
def test_an_unmeasured_point_on_the_tool_is_estimated(tmp_path, capsys, measure, extra,
                                                      true_ball):
    true_m, guess = tmp_path / 'true.yaml', tmp_path / 'guess.yaml'
    for ball, out in ((true_ball, true_m), ('0,0,0', guess)):
        rc, _, err = run(['import', str(UR5E), *CHAIN, '--ball', ball, '--measure', measure,
                          *extra, '--sigma-mm', '0.02', '--out', str(out)], capsys)
        assert rc == 0, err
    S, truth = tmp_path / 'S.csv', tmp_path / 'truth.yaml'
    rc, _, err = run(['simulate', '--model', str(true_m), '--out', str(S), '--poses', '50',
                      '--seed', '3', '--truth-out', str(truth)], capsys)
    assert rc == 0, err
    res = tmp_path / 'res.yaml'
    rc, out, err = run(['calibrate', str(S), '--model', str(guess), '--out', str(res)], capsys)
    assert rc == 0, err
    data = yaml.safe_load(res.read_text())
    assert data['residuals_mm']['after_rms'] < 0.2
    # the predicted points agree with the truth's on fresh poses (gauge-free)
    t, cal = load_model(truth), load_model(guess).with_values(
        {n: e['calibrated'] for n, e in data['parameters'].items()})
    q = np.random.default_rng(5).uniform(-2.0, 2.0, (30, 6))
    if measure == 'distance':
        p = np.array([t.get(f'pivot.{c}') for c in 'xyz'])
        pc = np.array([cal.get(f'pivot.{c}') for c in 'xyz'])
        d = np.linalg.norm(forward(t, q).E - p, axis=1) - np.linalg.norm(
            forward(cal, q).E - pc, axis=1)
        assert np.sqrt(np.mean(d ** 2)) < 0.5
    else:
        tool = np.array([cal.get(f'tool.{c}') for c in 'xyz'])
        assert abs(np.linalg.norm(tool) - np.linalg.norm([60, -20, 90])) < 10


def test_the_point_start_estimates_the_marker_with_the_frame():
    from rvcal_ros.measurement.point import register_with_point
    m = model_from_urdf(UR5E.read_text(), 'base_link', 'tool0', '0,0,0', '0,0,0', 1.0)
    q = np.random.default_rng(1).uniform(-2.0, 2.0, (20, 6))
    true_tool = np.array([60.0, -20.0, 90.0])
    E = forward(m.with_values(dict(zip(('tool.x', 'tool.y', 'tool.z'), true_tool))), q).E
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p = E @ R.T + [100.0, 200.0, 300.0]
    tool, R_fit, t_fit = register_with_point(m, q, p)
    assert np.allclose(tool, true_tool, atol=1e-4)
    assert np.allclose(R_fit, R, atol=1e-7) and np.allclose(t_fit, [100, 200, 300], atol=1e-4)
