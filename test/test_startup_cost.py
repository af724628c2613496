"""What every ``rvcal`` process pays before it calibrates (issue 20, the speed goal)."""
import subprocess
import sys


def test_the_package_does_not_import_scipy_spatial_until_a_pose_type_turns_something():
    """scipy.spatial takes a quarter of a second to import: only the pose type needs it."""
    code = ('import sys, numpy as np\n'
            'import rvcal_ros.cli\n'
            'from rvcal_ros.model import load_model\n'
            'load_model("config/rv3aj_paper.yaml")\n'
            'print("scipy.spatial" in sys.modules)\n'
            'from rvcal_ros.measurement import pose\n'
            'q = pose.Rotation.from_rotvec(np.zeros(3)).as_quat()\n'
            'print("scipy.spatial" in sys.modules, [float(x) for x in q])\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout.split('\n')
    assert out[0] == 'False'
    assert out[1] == 'True [0.0, 0.0, 0.0, 1.0]'


def test_a_calibration_runs_with_one_blas_thread_and_gives_the_count_back(monkeypatch):
    """Small products split among threads wait for busy cores: one thread, then as before."""
    import numpy as np
    import pytest
    from rvcal_ros import pipeline
    from rvcal_ros.estimation import blas
    api = blas._openblas()
    if api is None:
        pytest.skip('numpy has no OpenBLAS here')
    get, put = api
    put(2)
    seen = []
    monkeypatch.setattr(pipeline, '_calibrate_session', lambda *a: seen.append(int(get())))
    pipeline.calibrate_session(None, None, None)
    assert seen == [1] and int(get()) == 2
    with blas.one_thread():
        assert int(get()) == 1
        a = np.random.default_rng(0).standard_normal((120, 69))
        one = a @ a.T
    assert int(get()) == 2
    assert np.array_equal(one, a @ a.T)         # the same products


def test_nested_and_concurrent_blocks_give_the_count_back():
    import threading

    import pytest
    from rvcal_ros.estimation import blas
    api = blas._openblas()
    if api is None:
        pytest.skip('numpy has no OpenBLAS here')
    get, put = api
    put(2)
    inside, leave = threading.Event(), threading.Event()

    def other():
        with blas.one_thread():
            inside.set()
            leave.wait(10)
    t = threading.Thread(target=other)
    with blas.one_thread():
        t.start()
        assert inside.wait(10)
        with blas.one_thread():
            assert int(get()) == 1
    assert int(get()) == 1                      # the other block is still inside
    leave.set()
    t.join(10)
    assert int(get()) == 2
