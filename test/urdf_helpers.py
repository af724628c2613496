"""Small URDF writers and the independent forward kinematics (pytransform3d) for tests."""
from __future__ import annotations

import numpy as np

from conftest import ROOT


def joint_xml(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None,
              limits=(-3.0, 3.0), extra=''):
    axis_xml = f'<axis xyz="{" ".join(map(str, axis))}"/>' if axis is not None else ''
    lim = (f'<limit lower="{limits[0]}" upper="{limits[1]}" effort="1" velocity="1"/>'
           if kind in ('revolute', 'prismatic') and limits is not None else '')
    return (f'  <joint name="{name}" type="{kind}">\n'
            f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
            f'    <origin xyz="{" ".join(map(str, xyz))}" rpy="{" ".join(map(str, rpy))}"/>\n'
            f'    {axis_xml}{lim}{extra}\n  </joint>\n')


def robot_xml(links, joints, name='toy', head=''):
    body = ''.join(f'  <link name="{ln}"/>\n' for ln in links)
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n{head}{body}{"".join(joints)}</robot>\n'


def toy_urdf(**overrides) -> str:
    """
    Return a toy URDF chain.

    A chain with a fixed joint in the middle, a y-axis joint, a tilted axis, a prismatic
    joint, a continuous joint, and a branch (finger, camera) off the chain.
    """
    j = {
        'j1': joint_xml('j1', 'revolute', 'base', 'l1', (0.01, -0.02, 0.12), (0, 0, 0.3),
                        (0, 0, 1)),
        'mount': joint_xml('mount', 'fixed', 'l1', 'l1b', (0.03, 0.0, 0.05),
                           (1.5707963267948966, 0.1, -0.2)),
        'j2': joint_xml('j2', 'revolute', 'l1b', 'l2', (0.04, 0.0, 0.0), (0, -0.5, 0),
                        (0, 1, 0)),
        'slide': joint_xml('slide', 'prismatic', 'l2', 'l3', (0.3, 0.0, 0.01), (0, 0, 0),
                           (1, 0, 0), limits=(-0.05, 0.25)),
        'tilt': joint_xml('tilt', 'revolute', 'l3', 'l4', (0.0, 0.02, 0.25),
                          (0.2, 0.05, -0.1), (0.6, 0, 0.8)),
        'roll': joint_xml('roll', 'continuous', 'l4', 'l5', (0, 0, 0.08), (0, 0, 0),
                          (0, 0, -1)),
        'flange': joint_xml('flange', 'fixed', 'l5', 'tool0', (0, 0, 0.02), (0, 0, 0.7)),
        'finger': joint_xml('finger', 'prismatic', 'l5', 'finger_link', (0.02, 0, 0),
                            (0, 0, 0), (0, 1, 0), limits=(0, 0.04)),
        'camera': joint_xml('camera', 'fixed', 'l3', 'camera_link', (0.1, 0.1, 0.1),
                            (0, 0.3, 0)),
    }
    j.update(overrides)
    links = ['base', 'l1', 'l1b', 'l2', 'l3', 'l4', 'l5', 'tool0', 'finger_link',
             'camera_link']
    return robot_xml(links, list(j.values()))


TOY_MOVING = ['j1', 'j2', 'slide', 'tilt', 'roll']


def library_fk(urdf_text: str, base: str, tip: str, joint_values: dict,
               point_m=(0, 0, 0)) -> np.ndarray:
    """Return a point of the tip frame in the base frame (m), by pytransform3d's URDF FK."""
    from pytransform3d.urdf import UrdfTransformManager
    tm = UrdfTransformManager(check=False)
    tm.load_urdf(urdf_text)
    for name, v in joint_values.items():
        tm.set_joint(name, float(v))
    T = tm.get_transform(tip, base)
    return T[:3, :3] @ np.asarray(point_m, dtype=float) + T[:3, 3]


def library_fk_many(urdf_text: str, base: str, tip: str, names, q, point_m=(0, 0, 0)):
    from pytransform3d.urdf import UrdfTransformManager
    tm = UrdfTransformManager(check=False)
    tm.load_urdf(urdf_text)
    out = []
    for row in q:
        for n, v in zip(names, row):
            tm.set_joint(n, float(v))
        T = tm.get_transform(tip, base)
        out.append(T[:3, :3] @ np.asarray(point_m, dtype=float) + T[:3, 3])
    return np.array(out)


# the example UR5e and its import arguments (a ball-bar placement), as the CLI tests use them
UR5E = ROOT / 'config' / 'ur5e.urdf'
IMPORT = ['--base', 'base_link', '--tip', 'tool0', '--ball', '0,0,120', '--pivot',
          '500,-200,80', '--bar', '400']


def run_cli(argv, capsys):
    """Return rvcal's exit code, stdout and stderr for ``argv`` (in this process)."""
    from rvcal_ros.cli import main
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err
