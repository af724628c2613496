"""
Every registered measurement type through the whole product: the plugin contract.

simulate -> session log (MCAP) -> read -> pose table -> calibrate -> verify, through
``rvcal``, for each type in :data:`rvcal_ros.measurement.TYPES` (a new type's module is
taken in without a line here); the live capture (sim arm + recorder) is the ``live``
test at the end. The model of each type is the paper robot measured by it, as
``rvcal demo --measure`` makes it.
"""
import csv
from pathlib import Path

import numpy as np
import pytest

from rvcal_ros.cli import main
from rvcal_ros.cli.demo import instrument_variant
from rvcal_ros.measurement import TYPES
from rvcal_ros.model import load_model
from rvcal_ros.poses.measured import measures
from rvcal_ros.yamlfile import load_yaml

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
SIM = ['--poses', '30', '--rate', '50', '--hold', '1.0']


def type_model(tmp: Path, name: str) -> Path:
    """Write the paper robot measured by the type ``name``; return the file."""
    m = load_model(PAPER)
    if TYPES[name].value_names:
        m = instrument_variant(m, name)
    path = tmp / f'{name}.yaml'
    path.write_text(m.to_yaml(), encoding='utf-8')
    return path


@pytest.mark.parametrize('name', list(TYPES))
def test_every_type_simulates_logs_reads_tables_calibrates_and_verifies(tmp_path, name,
                                                                        capsys):
    kind = TYPES[name]
    model = type_model(tmp_path, name)
    truth, s1, s2 = tmp_path / 'truth.yaml', tmp_path / 's1.mcap', tmp_path / 's2.mcap'
    assert main(['simulate', '--model', str(model), '--out', str(s1), '--seed', '1',
                 '--captures', '--truth-out', str(truth)] + SIM) == 0
    assert main(['simulate', '--model', str(model), '--out', str(s2), '--seed', '2',
                 '--captures', '--true-model', str(truth)] + SIM) == 0
    # the log holds the type's own message, on its default topic
    assert main(['info', str(s1), '--model', str(model)]) == 0
    info = capsys.readouterr().out
    if kind.message_type:
        assert f'{kind.default_topic}: ' in info and kind.message_type in info
    # read -> table: the type's columns, in its units
    table = tmp_path / 't1.csv'
    assert main(['table', str(s1), '--model', str(model), '--out', str(table)]) == 0
    with open(table, newline='') as f:
        header = next(csv.reader(f))
    m = load_model(model)
    assert header == list(m.joint_names) + list(kind.value_names)
    # calibrate from the log and from its table: one result
    r_log, r_tab = tmp_path / 'r_log.yaml', tmp_path / 'r_tab.yaml'
    assert main(['calibrate', str(s1), '--model', str(model), '--out', str(r_log)]) == 0
    assert main(['calibrate', str(table), '--model', str(model), '--out', str(r_tab)]) == 0
    a, b = load_yaml(r_log.read_text()), load_yaml(r_tab.read_text())
    t = load_model(truth)
    assert a['parameters'] and a['parameters'].keys() == b['parameters'].keys()
    for key, p in a['parameters'].items():
        assert p['calibrated'] == pytest.approx(b['parameters'][key]['calibrated'],
                                                abs=1e-5), key
        # the calibration finds the truth: within 5 sigma of each estimated parameter
        if p['status'] == 'estimated':
            assert abs(p['calibrated'] - t.get(key)) < 5.0 * p['std'] + 2e-6, key
    # verify on a second session of the same true robot: the error is the noise's
    out = tmp_path / 'verify.yaml'
    assert main(['verify', str(r_log), str(s2), '--out', str(out)]) == 0
    v = load_yaml(out.read_text())['all']
    assert v['poses'] == 30
    assert np.isfinite(v['rms_mm']) and v['rms_mm'] < 0.5 * v['nominal_rms_mm'] + 0.2
    assert measures(m) == bool(kind.value_names)


def test_every_type_declares_its_wire_side_and_round_trips_its_message():
    """A type that measures names its message, topic and columns, and reads back its bytes."""
    rng = np.random.default_rng(0)
    for name, kind in TYPES.items():
        if not kind.value_names:
            assert not kind.message_type
            continue
        assert kind.message_type.count('/') == 2 and kind.default_topic.startswith('/')
        assert kind.width == len(kind.value_names) and kind.k >= 1
        v = kind.mean(kind.sample_noise(
            instrument_variant(load_model(PAPER), name),
            np.tile(kind.predict(instrument_variant(load_model(PAPER), name),
                                 np.zeros((1, 5))), (4, 1)), rng, 0.01))
        back = kind.decode(kind.encode(123, v, 'frame_a'))
        assert back.stamp_ns == 123 and back.frame_id == 'frame_a', name
        assert np.allclose(back.value, v, rtol=1e-6, atol=1e-3), name
        assert kind.problem(back.value) == '', name


# the type names standing in the product for something else: the accuracy quantity
# 'distance', the event and marker field 'pose', the compensator's target 'point', and
# the model file's default (a model without `measurement:` is a fixed ball-bar)
OTHER_MEANINGS = {
    ('model/robot.py', 'ballbar'), ('measurement/base.py', 'distance'),
    ('estimation/accuracy.py', 'distance'), ('estimation/verify.py', 'distance'),
    ('estimation/estimator.py', 'distance'),
    ('output/report.py', 'distance'), ('output/result.py', 'distance'),
    ('planning/placements.py', 'distance'), ('bag/book.py', 'pose'),
    ('measurement/markers.py', 'pose'), ('nodes/calibrator.py', 'pose'),
    ('poses/table.py', 'pose'), ('nodes/compensator.py', 'point')}


def test_nothing_outside_a_types_module_names_a_type():
    import ast
    root = ROOT / 'rvcal_ros'
    found = set()
    for f in sorted(root.rglob('*.py')):
        if f.parent.name == 'measurement' and f.stem in TYPES:
            continue
        for node in ast.walk(ast.parse(f.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Constant) and node.value in TYPES:
                found.add((f.relative_to(root).as_posix(), node.value))
    assert found - OTHER_MEANINGS == set()


@pytest.mark.live
@pytest.mark.parametrize('name', list(TYPES))
def test_every_type_captures_live_through_the_sim_arm_and_the_recorder(tmp_path, name):
    """Two captures: the recorder's /rvcal/measurements, its log and a table of it agree."""
    from rvcal_ros.nodes.common import QOS_LATCHED, QOS_RESULT, QOS_STREAM, message_class
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Int32

    from ros_helpers import RosClient, node_log, start_node, stop
    kind = TYPES[name]
    model = type_model(tmp_path, name)
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': str(model), 'rate_hz': 100.0, 'n_poses': 6,
                      'hold_s': 1.5, 'seed': 3, 'speed_deg_s': 120.0}, tmp_path)
    rec = start_node('rvcal_ros.nodes.recorder',
                     {'model_file': str(model), 'log_dir': str(tmp_path / 'rec'),
                      'still_window_s': 0.3, 'still_tolerance_deg': 0.1}, tmp_path,
                     name='rec')
    captured = []
    try:
        with RosClient() as c:
            hold = c.collect(Int32, '/rvcal/hold_index', QOS_RESULT)
            states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)
            meas = (c.collect(message_class(kind.message_type), '/rvcal/measurements',
                              QOS_LATCHED, raw=True) if kind.message_type else [])
            assert c.wait_for_service('/rvcal/capture', timeout=30.0), node_log(rec)
            for _ in range(5):                       # holds: two captures wanted
                if len(captured) == 2:
                    break
                assert c.spin_until(lambda: hold and hold[-1].data >= 0, 30.0), \
                    node_log(sim)[-2000:]
                h = hold[-1].data
                # 0.7 s of the hold's joint states (at 100 Hz) received: a still window
                n = len(states) + 70
                assert c.spin_until(lambda: len(states) >= n, 30.0)
                r = c.call_trigger('/rvcal/capture', timeout=20.0)
                if r.success:
                    captured.append(r.message)
                assert c.spin_until(lambda: hold[-1].data != h, 30.0)
            assert len(captured) == 2, node_log(rec)[-3000:]
            if kind.message_type:
                assert c.spin_until(lambda: len(meas) >= 2, 10.0)
    finally:
        assert stop(rec) == 0, node_log(rec)[-3000:]
        assert stop(sim) == 0, node_log(sim)[-3000:]
    (session,) = (tmp_path / 'rec').iterdir()
    table = tmp_path / 'captures.csv'
    assert main(['table', str(session), '--model', str(model), '--out', str(table)]) == 0
    with open(table, newline='') as f:
        rows = list(csv.reader(f))
    m = load_model(model)
    assert rows[0] == list(m.joint_names) + list(kind.value_names) and len(rows) == 3
    if kind.message_type:
        live = np.array([kind.decode(bytes(d)).value for d in meas[:2]])
        logged = np.array([[float(x) for x in row[m.n_joints:]] for row in rows[1:]])
        assert np.allclose(logged * kind.table_scale, live, rtol=0, atol=1e-9)
        assert all(kind.problem(v) == '' for v in live)


def test_a_model_file_of_any_type_reads_through_the_model_package_alone(tmp_path):
    """The types register with the model reader however the package is first imported."""
    import subprocess
    import sys
    for name in TYPES:
        path = type_model(tmp_path, name)
        out = subprocess.run([sys.executable, '-c', 'import sys\n'
                              'from rvcal_ros.model import load_model\n'
                              'print(load_model(sys.argv[1]).measurement.type)', str(path)],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0 and out.stdout.strip() == name, out.stderr[-2000:]
