"""
Simulated arm across processes, and the recorder capturing its holds (the demo path).

The recorder here is started from config/recorder.yaml (``--params-file``) with the
log folder overridden on the command line.
"""
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Int32

from rvcal_ros.bag.cdr import decode_joint_state
from rvcal_ros.model import load_model
from rvcal_ros.nodes.common import QOS_RESULT, QOS_STREAM
from ros_helpers import MODEL, REPO, RosClient, log_says, node_log, start_node, stop

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

RATE = 250.0


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('sim_arm')
    truth = tmp / 'truth.yaml'
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': MODEL, 'rate_hz': RATE, 'n_poses': 4, 'hold_s': 1.5,
                      'seed': 3, 'truth_out': str(truth)}, tmp)
    rec = start_node('rvcal_ros.nodes.recorder', None, tmp,
                     ros_args=['--params-file', 'config/recorder.yaml',
                               '-p', f'log_dir:={tmp / "sessions"}',
                               '-p', 'still_timeout_s:=1.0'])
    with RosClient() as c:
        states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)
        holding = c.collect(Bool, '/rvcal/holding', QOS_RESULT)
        hold_index = c.collect(Int32, '/rvcal/hold_index', QOS_RESULT)
        assert c.spin_until(lambda: len(states) > 10, 20.0), node_log(sim)
        assert c.wait_for_service('/rvcal/capture'), node_log(rec)
        yield c, sim, rec, tmp, truth, states, holding, hold_index
    for p in (sim, rec):
        if p.poll() is None:
            p.kill()
            p.wait(5)


def test_publishes_model_joints_at_the_rate(rig):
    c, sim, rec, tmp, truth, states, holding, hold_index = rig
    n0 = len(states)
    # the stream keeps coming; its rate is measured in bench/bench_sim_arm.py, not here
    assert c.spin_until(lambda: len(states) >= n0 + int(RATE), 30.0), (len(states) - n0)
    msg = decode_joint_state(states[-1])
    assert list(msg.names) == load_model(MODEL).joint_names
    assert np.all(np.isfinite(msg.position))


def test_truth_file_is_a_perturbed_model(rig):
    truth = load_model(rig[4])
    nominal = load_model(MODEL)
    assert truth.joint_names == nominal.joint_names
    assert not np.allclose(truth.vector, nominal.vector)


def test_holds_are_announced_and_captured_by_the_recorder(rig):
    c, sim, rec, tmp, truth, states, holding, hold_index = rig
    captured = []
    seen = set()
    for _ in range(2):
        # wait for the next hold to start, then capture (the recorder waits to settle)
        n = len(hold_index)
        assert c.spin_until(lambda: len(hold_index) > n and hold_index[-1].data >= 0, 20.0)
        assert c.spin_until(lambda: holding[-1].data is True, 5.0)
        seen.add(hold_index[-1].data)
        r = c.call_trigger('/rvcal/capture')
        assert r.success, r.message
        captured.append(r.message)
    assert len(seen) == 2
    assert captured[0].startswith('pose 0') and captured[1].startswith('pose 1')
    # while moving, holding goes false and hold_index to -1
    assert any(m.data == -1 for m in hold_index) or c.spin_until(
        lambda: hold_index[-1].data == -1, 10.0)
    assert any(m.data is False for m in holding)


def test_parameters_are_read_only_with_ranges(rig):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    c = rig[0]
    client = AsyncParameterClient(c.node, '/rvcal/sim_arm')
    assert c.spin_until(client.services_are_ready, 15.0)
    names = ['model_file', 'rate_hz', 'n_poses', 'seed', 'hold_s', 'speed_deg_s',
             'truth_out', 'loop']
    f = client.describe_parameters(names)
    assert c.spin_until(f.done)
    d = dict(zip(names, f.result().descriptors))
    assert all(d[n].read_only and d[n].description for n in names)
    assert d['rate_hz'].floating_point_range[0].to_value == 5000.0
    assert d['n_poses'].integer_range[0].from_value == 1
    f = client.set_parameters([Parameter('rate_hz', value=100.0)])
    assert c.spin_until(f.done)
    (res,) = f.result().results
    assert not res.successful and 'read-only' in res.reason


def test_joint_state_stamps_follow_the_node_clock(tmp_path):
    """With use_sim_time the stamps are on /clock's time base (here 1000 s on)."""
    import threading
    import time

    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    from rvcal_ros.nodes.common import QOS_STATUS
    ns = '/simclock'
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': MODEL, 'rate_hz': 100.0, 'n_poses': 2,
                      'use_sim_time': True}, tmp_path,
                     ros_args=['-r', f'__ns:={ns}', '-r', f'/joint_states:={ns}/joint_states'])
    try:
        with RosClient('simclock') as c:
            states = c.collect(JointState, f'{ns}/joint_states', QOS_STREAM, raw=True)
            clock = c.publisher(Clock, '/clock', QOS_STATUS)
            stopped = threading.Event()
            t0 = time.monotonic()

            def tick():
                while not stopped.is_set():
                    s, n = divmod(10**12 + int((time.monotonic() - t0) * 1e9), 10**9)
                    try:
                        clock.publish(Clock(clock=Time(sec=s, nanosec=n)))
                    except Exception:  # noqa: BLE001 - the client closed
                        return
                    stopped.wait(0.01)
            threading.Thread(target=tick, daemon=True).start()
            assert c.spin_until(lambda: len(states) > 20, 20.0), node_log(sim)
            stamps = [decode_joint_state(m).stamp_ns for m in states[-10:]]
            stopped.set()
        assert all(10**12 <= t < 10**12 + 120 * 10**9 for t in stamps), stamps
        assert stop(sim) == 0, node_log(sim)
    finally:
        if sim.poll() is None:
            sim.kill()


def test_both_nodes_exit_cleanly_on_sigterm(rig):
    c, sim, rec, tmp, *_ = rig
    assert stop(sim) == 0, node_log(sim)
    assert stop(rec) == 0, node_log(rec)
    (folder,) = (tmp / 'sessions').iterdir()
    assert (folder / 'metadata.yaml').exists()


def test_unmodelled_errors_are_parameters_and_in_the_truth(tmp_path):
    """backlash_deg, compliance, bent_link_deg: in the log and in the truth file."""
    truth = tmp_path / 'truth.yaml'
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': MODEL, 'rate_hz': 100.0, 'n_poses': 3, 'hold_s': 0.5,
                      'truth_out': str(truth), 'backlash_deg': 0.05, 'compliance': 0.002,
                      'bent_link_deg': 0.03}, tmp_path)
    try:
        with RosClient() as c:
            states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)
            assert c.spin_until(lambda: len(states) > 5, 20.0), node_log(sim)
        said = 'backlash 0.05 deg, compliance 0.002 deg/(N m), bent link 0.03 deg'
        assert log_says(sim, said), node_log(sim)
        t = load_model(truth)
        assert t.get('J2.compliance') == 0.002 and abs(t.get('J3.beta') - 0.03) < 1e-9
    finally:
        stop(sim)


@pytest.mark.parametrize('params, text', [
    ({'backlash_deg': -0.1}, 'backlash_deg'),
    ({'bent_link': 'J2.a=1'}, 'J2.a is free'),
    ({'bent_link': 'twist'}, 'bent_link'),
])
def test_bad_unmodelled_parameters_exit_2(tmp_path, params, text):
    import subprocess

    from ros_helpers import node_command, ros_env
    p = subprocess.run(node_command('rvcal_ros.nodes.sim_arm', {'model_file': MODEL, **params}),
                       env=ros_env(tmp_path), cwd=str(tmp_path.parent), capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert text in p.stderr and 'Traceback' not in p.stderr


def test_a_hold_reads_the_measured_value_of_the_offline_simulation(tmp_path):
    """
    At a hold the instrument reads the hold's measured value (its noise drawn once).

    As ``rvcal simulate`` writes it: a capture averages its window's samples, and that
    must not average the model's ``sigma_mm`` away (the live point demo's calibration
    said "is noise_deg or sigma_mm set too high?" of the shipped model when it did).
    """
    from geometry_msgs.msg import PointStamped

    from rvcal_ros.simulate import Unmodelled, parse_bent_link, simulate_session
    point = str(REPO / 'config' / 'rv3aj_paper_point.yaml')
    deg, named = parse_bent_link('')
    sim = simulate_session(load_model(point), 3, 5, rate_hz=100.0, hold_s=1.0,
                           speed_deg_s=60.0, return_to_start=True,
                           unmodelled=Unmodelled(0.0, 0.0, deg, named))
    want = np.asarray(sim.values) / 1000.0                     # m, per hold
    proc = start_node('rvcal_ros.nodes.sim_arm',
                      {'model_file': point, 'rate_hz': 100.0, 'n_poses': 3, 'seed': 5,
                       'hold_s': 1.0, 'speed_deg_s': 60.0, 'measurement_noise_mm': 0.0},
                      tmp_path)
    try:
        with RosClient() as c:
            got = c.collect(PointStamped, '/instrument/point', QOS_STREAM)

            def seen(h):
                return any(np.allclose([m.point.x, m.point.y, m.point.z], want[h],
                                       rtol=0, atol=1e-9) for m in got)
            assert c.spin_until(lambda: seen(0) and seen(1), 40.0), \
                (len(got), node_log(proc)[-2000:])
    finally:
        assert stop(proc) == 0
