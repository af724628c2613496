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
from rvcal_ros.model import load_model

from instrument_helpers import instrument_model
from ros_helpers import MODEL, RosClient, node_log, start_node, stop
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


def _capture(r):
    """
    Capture in the next hold; a hold missed on a busy machine is retried.

    Missed: the arm moving, or the hold's still window not yet full of samples (a sim arm
    just started, its stream late).
    """
    for _ in range(3):
        got = r.capture_in_hold()
        if got.success or not (' moved ' in got.message or 's of data, need' in got.message):
            return got
    return got


def _calibrator_status(r, c, test, timeout=30.0) -> dict:
    assert c.spin_until(lambda: test(r.recorder_status('calibrator')), timeout), \
        r.recorder_status('calibrator')
    return r.recorder_status('calibrator')


def test_a_ballbar_verified_at_the_new_pivot_the_guidance_proposes(tmp_path, capsys):
    """
    One ball-bar placement, then the verify placement the live status proposes.

    The calibration of one placement cannot see along its sphere: the calibrator's status
    proposes a verify pivot, a setup name and poses. The bar is moved there (a second
    sim arm: the same true robot, its pivot where proposed); with role verify the
    recorder's ``setup`` names the new pivot (refused before: not in the model), its
    first 4 captures register the pivot alone, the next are judged; the calibrator's
    answer and status give the figures and say the session is verified (the verdict's
    evidence), and ``rvcal verify --register`` of the same captures gives the same.
    """
    from rvcal_ros.poses.table import write_table
    n_fit, n_reg, n_judged = 30, 6, 10
    model = load_model(MODEL)
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': MODEL, 'rate_hz': RATE, 'n_poses': n_fit + 2,
                      'hold_s': HOLD_S, 'seed': 7, 'truth_out': str(tmp_path / 't1.yaml'),
                      'speed_deg_s': 120.0}, tmp_path)
    rec = start_node('rvcal_ros.nodes.recorder',
                     {'model_file': MODEL, 'log_dir': str(tmp_path / 'rec'),
                      'still_window_s': WINDOW, 'still_tolerance_deg': 0.1,
                      'stale_s': 0.5}, tmp_path, name='rec')
    cal = start_node('rvcal_ros.nodes.calibrator',
                     {'model_file': MODEL, 'log_dir': str(tmp_path / 'results')}, tmp_path,
                     name='cal')
    procs = [sim, rec, cal]
    try:
        with RosClient() as c:
            assert c.wait_for_service('/rvcal/capture', timeout=30.0), node_log(rec)
            r = Rig(c, tmp_path, MODEL, sim, rec)
            while len(r.captures()) < n_fit:
                got = _capture(r)
                assert got.success, got.message
            assert c.spin_until(lambda: len(r.poses) == n_fit, 15.0)
            answer = c.call_trigger('/rvcal/calibrate', timeout=60.0)
            assert answer.success, answer.message + node_log(cal)[-3000:]
            first = yaml.safe_load(r.results[-1].data) if c.spin_until(
                lambda: r.results, 15.0) else {}
            assert first['verdict']['evidence'] == 'forecast', first['verdict']
            v = _calibrator_status(r, c, lambda v: 'verify_pivot_mm' in v)
            assert 'verify at a new pivot: move the pivot to (' in v['message'], v['message']
            assert v['verified'] == 'false' and v['verify_setup'] == 'verify'
            assert 'verify_target_deg.1' in v and 'verify_target_deg.12' in v
            pivot = [float(x) for x in v['verify_pivot_mm'].split()]
            # the bar moved to the proposed pivot: the same true robot (same seed) there
            stop(sim)
            d = model.to_dict()
            d['pivot'] = dict(zip('xyz', pivot))
            moved = tmp_path / 'at_verify.yaml'
            moved.write_text(yaml.safe_dump(d, sort_keys=False))
            sim = start_node('rvcal_ros.nodes.sim_arm',
                             {'model_file': str(moved), 'rate_hz': RATE,
                              'n_poses': n_reg + n_judged + 4, 'hold_s': HOLD_S, 'seed': 7,
                              'truth_out': str(tmp_path / 't2.yaml'), 'speed_deg_s': 120.0},
                             tmp_path)
            procs[0] = r.sim = sim
            # with role calibrate the new name is refused (a typo of a placement)
            with pytest.raises(AssertionError, match='set role verify first'):
                set_param(c, '/rvcal/recorder', 'setup', 'verify')
            set_param(c, '/rvcal/recorder', 'role', 'verify')
            set_param(c, '/rvcal/recorder', 'setup', 'verify')
            assert c.spin_until(lambda: 'new pivot verify: registering, 0 of 6' in
                                r.recorder_status().get('station', ''), 15.0), \
                r.recorder_status()
            replies = []
            for _ in range(n_reg + n_judged):
                got = _capture(r)
                assert got.success, got.message
                replies.append(got.message)
            assert all(', setup verify, role register' in m for m in replies[:n_reg])
            assert 'registered on its first 6 captures' in replies[n_reg - 1]
            assert all(', role verify' in m for m in replies[n_reg:]), replies
            caps = r.captures()
            assert c.spin_until(lambda: len(r.poses) == len(caps), 15.0)
            answer = c.call_trigger('/rvcal/calibrate', timeout=60.0)
            assert answer.success, answer.message + node_log(cal)[-3000:]
            assert f'poses {n_fit}/{n_fit} used' in answer.message, answer.message
            assert f'pivot verify: registered on {n_reg} captures (' in answer.message
            assert f'{n_judged} judged: realised ' in answer.message
            assert 'verified on 10 held-out poses at setup verify' in answer.message
            assert c.spin_until(lambda: len(r.results) >= 2, 15.0)
            data = yaml.safe_load(r.results[-1].data)
            st = data['verify']['stations']['verify']
            assert st['registered'] == n_reg and st['poses'] == n_judged
            assert data['verdict']['evidence'] == 'verified', data['verdict']
            v = _calibrator_status(r, c, lambda v: v.get('verified') == 'true')
            assert 'verify_pivot_mm' not in v            # verified: nothing more proposed
            assert float(v['verify.station.verify.rms_mm']) == st['rms_mm']
            qv = np.array([m.position for m in r.poses if m.header.frame_id == 'verify'])
    finally:        # every node stopped before any is judged: none left running
        codes = [(p, stop(p)) for p in procs if p.poll() is None]
        for p, code in codes:
            assert code == 0, node_log(p)[-3000:]
    # the same true robot at both placements
    t1, t2 = (load_model(str(tmp_path / f)) for f in ('t1.yaml', 't2.yaml'))
    for n in model.free:
        if not n.startswith('pivot'):
            assert t1.get(n) == t2.get(n), n
    # offline, the same captures: rvcal verify --register gives the same figures
    result, table, out = tmp_path / 'r.yaml', tmp_path / 'v.csv', tmp_path / 'v.yaml'
    result.write_text(r.results[-1].data)
    roles = ['register'] * n_reg + ['verify'] * n_judged
    write_table(table, model, qv, roles=roles)
    capsys.readouterr()
    assert main(['verify', str(result), str(table), '--register', 'role=register',
                 '--out', str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    off = doc['all']
    assert off['registered']['poses'] == n_reg and off['poses'] == n_judged
    assert off['registered']['rms_mm'] == pytest.approx(st['registration_rms_mm'], abs=2e-5)
    for k in ('rms_mm', 'max_mm', 'noise_rms_mm', 'registration_noise_rms_mm'):
        assert off[k] == pytest.approx(st[k], abs=2e-5), k
    assert off['predicted_rms_mm'] == pytest.approx(st['predicted_rms_mm'], rel=2e-3)
    live, said = data['verdict'], doc['verdict']
    assert said['evidence'] == 'verified' and said['status'] == live['status']
    for k in ('realised_mm', 'upper_mm'):
        assert said[k] == pytest.approx(live[k], rel=1e-3), k
    print(f"\nlive new pivot at {pivot}: registered on {n_reg} "
          f"({st['registration_rms_mm']:.4f} mm RMS left), {n_judged} judged: realised "
          f"{st['rms_mm']:.4f} mm RMS, predicted {st['predicted_rms_mm']:.4f} mm; verdict "
          f"{live['status']} ({live['realised_mm']:.4f} mm, bound {live['upper_mm']:.4f}); "
          f"first calibration predicted {first['verdict']['predicted_mm']}")
