"""
A tracker moved mid-session, re-registered live: the recorder's new station, the nodes.

The real nodes run as processes (ros_helpers): ``rvcal_sim_arm`` with a simulated laser
tracker, the recorder and the calibrator. After the calibrating captures the tracker is
moved (the sim arm's ``tracker_moved_*``) and the recorder's ``setup`` names a new
station: its first ``register_captures`` captures register the instrument there (role
register), the next are judged (role verify); the recorder's status says when it is
registered, the calibrator's answer and status give the station's figures, and ``rvcal
calibrate`` of the session log gives the same.
"""
import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main

from instrument_helpers import instrument_model
from ros_helpers import RosClient, node_log, start_node, stop
from test_live_instruments import HOLD_S, RATE, WINDOW, Rig, set_param

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live


def test_a_new_station_registers_on_its_first_captures(tmp_path, capsys):
    model = instrument_model(tmp_path, 'point', sigma_mm=0.05)
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': model, 'rate_hz': RATE, 'n_poses': 40, 'hold_s': HOLD_S,
                      'seed': 7, 'truth_out': str(tmp_path / 'truth.yaml'),
                      'speed_deg_s': 120.0}, tmp_path)
    rec = start_node('rvcal_ros.nodes.recorder',
                     {'model_file': model, 'log_dir': str(tmp_path / 'rec'),
                      'still_window_s': WINDOW, 'still_tolerance_deg': 0.1,
                      'stale_s': 0.5, 'measurement_still_mm': 0.5}, tmp_path, name='rec')
    cal = start_node('rvcal_ros.nodes.calibrator',
                     {'model_file': model, 'log_dir': str(tmp_path / 'results')}, tmp_path,
                     name='cal')
    procs = [sim, rec, cal]
    try:
        with RosClient() as c:
            assert c.wait_for_service('/rvcal/capture', timeout=30.0), node_log(rec)
            r = Rig(c, tmp_path, model, sim, rec)
            while len(r.captures()) < 12:
                got = r.capture_in_hold()
                assert got.success, got.message
            # the tracker moved by 200 mm and 10 deg; the recorder names its new station
            set_param(c, '/rvcal/sim_arm', 'tracker_moved_x_mm', 200.0)
            set_param(c, '/rvcal/sim_arm', 'tracker_moved_yaw_deg', 10.0)
            set_param(c, '/rvcal/recorder', 'setup', 'B2')
            assert c.spin_until(lambda: 'registering, 0 of 4' in
                                r.recorder_status().get('station', ''), 15.0), \
                r.recorder_status()
            replies = []
            for _ in range(7):
                got = r.capture_in_hold()
                assert got.success, got.message
                replies.append(got.message)
            assert all(', setup B2, role register' in m for m in replies[:4]), replies
            assert 'registering, 3 of 4 captures' in replies[2], replies[2]
            assert 'registered on its first 4 captures' in replies[3], replies[3]
            assert all(', role verify' in m for m in replies[4:]), replies
            assert [e['role'] for e in r.captures()][-7:] == ['register'] * 4 + ['verify'] * 3
            assert c.spin_until(lambda: 'registered on its first 4' in
                                r.recorder_status().get('message', ''), 15.0)
            caps = r.captures()
            assert c.spin_until(lambda: len(r.meas) == len(r.poses) == len(caps), 15.0)
            answer = c.call_trigger('/rvcal/calibrate', timeout=60.0)
            assert answer.success, answer.message + node_log(cal)[-3000:]
            assert 'poses 12/12 used' in answer.message, answer.message
            assert 'station B2: registered on 4 captures (' in answer.message, answer.message
            assert '3 judged: realised ' in answer.message
            assert c.spin_until(lambda: r.results, 15.0)
            data = yaml.safe_load(r.results[-1].data)
            st = data['verify']['stations']['B2']
            assert st['registered'] == 4 and st['poses'] == 3
            # the moved tracker's error is gone: of the size predicted (with the
            # registration's uncertainty), far below the 200 mm it moved
            assert st['rms_mm'] < 2.5 * st['predicted_rms_mm'] and st['rms_mm'] < 1.0
            assert c.spin_until(lambda: 'station B2: registered on 4' in
                                r.recorder_status('calibrator').get('message', ''), 15.0), \
                r.recorder_status('calibrator')
    finally:
        for p in procs:
            if p.poll() is None:
                assert stop(p) == 0, node_log(p)[-3000:]
    # the session log, offline: the same fit and the same station figures
    log = next((tmp_path / 'rec').iterdir())
    out = tmp_path / 'offline.yaml'
    capsys.readouterr()
    assert main(['calibrate', str(log), '--model', model, '--out', str(out)]) == 0
    assert 'station B2: registered on 4 captures' in capsys.readouterr().out
    off = yaml.safe_load(out.read_text())['verify']['stations']['B2']
    for k in ('registered', 'poses', 'registration_rms_mm', 'rms_mm', 'predicted_rms_mm'):
        assert off[k] == pytest.approx(st[k], abs=1e-4), k
    assert np.isfinite(off['rms_mm'])
    # verify --verify-captures leaves the station's captures to its registration
    assert main(['verify', str(out), str(log), '--verify-captures']) == 2
    err = capsys.readouterr().err
    assert 'new station B2 (7: registered live' in err and 'no pose to verify' in err
