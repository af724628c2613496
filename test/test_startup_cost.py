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
