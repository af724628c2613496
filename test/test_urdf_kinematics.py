"""
convention: urdf chains: FK against an independent 4x4 implementation.

Analytic Jacobians against finite differences; several setups in one residual.
"""
import numpy as np
from hypothesis import given, settings, strategies as st

from rvcal_ros.estimation.residual import residual
from rvcal_ros.model import model_from_dict
from rvcal_ros.model.kinematics import forward

from test_kinematics import _fd

CHAIN = [
    {'name': 'base_yaw', 'type': 'revolute', 'xyz': [0, 0, 120], 'rpy': [0, 0, 0],
     'axis': [0, 0, 1], 'limits': [-170, 170]},
    {'name': 'mount', 'type': 'fixed', 'xyz': [10, -5, 30], 'rpy': [90, 0, 15]},
    {'name': 'shoulder', 'type': 'revolute', 'xyz': [40, 0, 0], 'rpy': [0, -90, 0],
     'axis': [0, 1, 0], 'theta_offset': 1.5, 'limits': [-120, 120]},
    {'name': 'slide', 'type': 'prismatic', 'xyz': [300, 0, 0], 'rpy': [0, 0, 0],
     'axis': [1, 0, 0], 'offset': 2.0, 'limits': [-50, 250]},
    {'name': 'tilt', 'type': 'revolute', 'xyz': [0, 20, 250], 'rpy': [12, 5, -7],
     'axis': [0.6, 0, 0.8], 'limits': [-90, 90]},
    {'name': 'roll', 'type': 'continuous', 'xyz': [0, 0, 80], 'rpy': [0, 0, 0],
     'axis': [0, 0, -1]},
]


def urdf_model(**extra):
    d = {'rvcal_model': 1, 'name': 'toy', 'convention': 'urdf', 'joints': CHAIN,
         'tool': {'x': 15, 'y': 0, 'z': 60}, 'pivot': {'x': 400, 'y': 100, 'z': 0},
         'bar_length': 350.0, 'free': 'auto'}
    if 'setups' in extra:
        del d['pivot'], d['bar_length']
    d.update(extra)
    return model_from_dict(d, 'toy.yaml')


def _rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def _axis_angle(a, t):
    a = np.asarray(a, float) / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def reference_E(model, q):
    """Return E by the URDF joint semantics written out in 4x4 transforms, from the model file."""
    d = model.to_dict()
    out = []
    for qi in q:
        T = np.eye(4)
        k = 0
        for j in d['joints']:
            Orig = np.eye(4)
            Orig[:3, :3] = _rpy(*np.radians(j['rpy']))
            Orig[:3, 3] = j['xyz']
            M = np.eye(4)
            if j['type'] in ('revolute', 'continuous'):
                M[:3, :3] = _axis_angle(j['axis'], qi[k] + np.radians(j['theta_offset']))
                k += 1
            elif j['type'] == 'prismatic':
                M[:3, 3] = np.asarray(j['axis']) / np.linalg.norm(j['axis']) * (
                    qi[k] * 1000.0 + j['offset'])
                k += 1
            T = T @ Orig @ M
        t = d['tool']
        out.append((T @ [t['x'], t['y'], t['z'], 1.0])[:3])
    return np.array(out)


def test_layout_of_a_urdf_chain():
    m = urdf_model()
    assert m.joint_names == ['base_yaw', 'shoulder', 'slide', 'tilt', 'roll']
    assert 'mount.yaw' in m.layout and 'mount.theta_offset' not in m.layout
    assert m.layout.param('slide.offset').unit == 'mm'
    assert m.layout.param('shoulder.theta_offset').unit == 'deg'
    assert m.layout.param('tilt.roll').unit == 'deg' and m.get('tilt.roll') == 12
    assert 'bar_length' not in m.free and 'pivot.x' in m.free and 'mount.x' in m.free
    assert m.limits[4].tolist() == [-360, 360]            # continuous
    assert m.prismatic.tolist() == [False, False, True, False, False]


def _perturbed(seed: int, sd: float, n: int):
    """Return the test chain, its vector moved by N(0, sd) and n poses within its joints."""
    m = urdf_model()
    rng = np.random.default_rng(seed)
    v = m.vector + rng.normal(0, sd, m.vector.shape)
    q = rng.uniform(-2, 2, (n, m.n_joints))
    q[:, 2] = rng.uniform(-0.05, 0.25, n)                  # the prismatic joint, metres
    return m, v, q


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_urdf_fk_matches_an_independent_implementation(seed):
    m, v, q = _perturbed(seed, 2.0, 6)
    m = m.with_vector(v)
    E = forward(m, q, jacobians=False).E
    assert np.allclose(E, reference_E(m, q), atol=1e-9)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_urdf_jacobians_match_finite_differences(seed):
    m, v, q = _perturbed(seed, 1.0, 5)
    res = residual(m, q, v)
    Jp = _fd(lambda x: residual(m, q, x, jacobians=False).r, v)
    assert np.allclose(res.dr_dp, Jp, atol=2e-5 * max(1, np.abs(Jp).max()))
    Jq = np.stack([_fd(lambda x: residual(m, x[None], v, jacobians=False).r, qi, h=1e-7)[0]
                   for qi in q])
    assert np.allclose(res.dr_dq, Jq, rtol=1e-5, atol=2e-4 * max(1, np.abs(Jq).max()))
    # the full dE/dp agrees with the projection used by the residual
    kin = forward(m, q, vector=v)
    JE = _fd(lambda x: forward(m, q, jacobians=False, vector=x).E, v)
    assert np.allclose(kin.jacobian(), JE, atol=2e-5 * max(1, np.abs(JE).max()))


def test_two_setups_share_the_robot():
    m = urdf_model(bars={'short': 300.0, 'long': 420.0},
                   setups=[{'name': 'A', 'pivot': {'x': 400, 'y': 100, 'z': 0},
                            'bar': 'short'},
                           {'name': 'B', 'pivot': {'x': -200, 'y': 350, 'z': 150},
                            'bar': 'long'}])
    m_pivot = {k: m.get(k) for k in ('A.pivot.x', 'B.pivot.z', 'bar.short', 'bar.long')}
    assert m_pivot == {'A.pivot.x': 400, 'B.pivot.z': 150, 'bar.short': 300,
                       'bar.long': 420}
    assert m.setup_names == ['A', 'B'] and m.layout.param('bar.long').prior == 0.01
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, (6, m.n_joints))
    setup = np.array([0, 1, 1, 0, 1, 0])
    res = residual(m, q, setup=setup)
    E = forward(m, q, jacobians=False).E
    D = np.where(setup[:, None] == 0, [400, 100, 0], [-200, 350, 150])
    L = np.where(setup == 0, 300.0, 420.0)
    assert np.allclose(res.r, np.linalg.norm(E - D, axis=1) - L, atol=1e-9)
    Jp = _fd(lambda x: residual(m, q, x, jacobians=False, setup=setup).r, m.vector)
    assert np.allclose(res.dr_dp, Jp, atol=2e-5 * max(1, np.abs(Jp).max()))
    assert np.all(res.dr_dp[setup == 0, m.index('B.pivot.x')] == 0)
    back = model_from_dict(m.to_dict(), 'again')
    assert back.layout.names == m.layout.names and np.array_equal(back.vector, m.vector)
