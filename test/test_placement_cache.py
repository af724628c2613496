"""The advice's reachable samples are computed once per model (issue 20, the speed goal)."""
import numpy as np

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import load_model
from rvcal_ros.planning import cache, reachable
from rvcal_ros.planning.placements import advice_for
from rvcal_ros.simulate import simulate_session


def _same(a, b):
    assert a.text() == b.text()
    assert np.array_equal(a.targets, b.targets)
    assert np.array_equal(a.move_targets, b.move_targets)


def test_the_advice_samples_once_and_says_the_same_from_memory_and_disk(
        tmp_path, monkeypatch):
    m = load_model('config/rv3aj_paper.yaml')
    sim = simulate_session(m, 20, seed=5, rate_hz=20, hold_s=0.5)
    res = calibrate(m, sim.hold_means())
    calls = []
    real = reachable._sample_placements

    def counted(*a, **kw):
        calls.append(len(a[1]))
        return real(*a, **kw)
    monkeypatch.setattr(reachable, '_sample_placements', counted)
    monkeypatch.setenv('RVCAL_CACHE_DIR', str(tmp_path / 'cache'))
    cache.clear_memo()
    first = advice_for(res)
    computed = len(calls)
    assert computed >= 1 and list((tmp_path / 'cache').glob('*.npz'))
    again = advice_for(res)                     # from memory
    assert len(calls) == computed
    _same(first, again)
    cache.clear_memo()
    from_disk = advice_for(res)                 # another process: from the disk
    assert len(calls) == computed
    _same(first, from_disk)
    monkeypatch.setenv('RVCAL_CACHE_DIR', 'off')
    cache.clear_memo()
    fresh = advice_for(res)                     # computed again, nothing written
    assert len(calls) == 2 * computed
    _same(first, fresh)


def test_a_damaged_cache_entry_is_recomputed(tmp_path, monkeypatch):
    monkeypatch.setenv('RVCAL_CACHE_DIR', str(tmp_path))
    cache.clear_memo()
    rng = np.random.default_rng(3)
    name = 'x' * 32
    (tmp_path / f'{name}.npz').write_bytes(b'not an npz')
    out = cache.cached(name, rng, lambda: [rng.random(3)])
    want = np.random.default_rng(3).random(3)
    assert np.array_equal(out[0], want)


def test_candidate_rows_build_one_placement_view_per_model(monkeypatch):
    """The advice's tens of candidates share one placement view: the same rows, bit for bit."""
    from rvcal_ros.estimation.residual import pose_sigma, residual
    from rvcal_ros.planning import criteria
    from rvcal_ros.planning.grid import pivot_grid
    from rvcal_ros.planning.placements import default_region
    m = load_model('config/rv3aj_paper_cells.yaml')
    q = np.random.default_rng(0).uniform(m.q_limits[:, 0], m.q_limits[:, 1],
                                         (30, m.n_joints))
    built = []
    real = criteria.placement_model

    def counted(*a, **kw):
        built.append(a[1])
        return real(*a, **kw)
    monkeypatch.setattr(criteria, 'placement_model', counted)
    rn = criteria.robot_names(m)
    for p in pivot_grid(default_region(m))[:6]:
        for bar in (m.bar_of(0), 250.0):
            got = criteria.candidate_rows(m, criteria.Candidate(p.copy(), bar, '', q))
            own = real(m, p, bar)                   # the view of this placement alone
            idx = own.layout.indices(rn + [f'pivot.{c}' for c in criteria.pivot_fields(m)])
            res = residual(own, q, columns=idx)
            J = res.dr_dp[:, idx] / pose_sigma(own, res.dr_dq)[:, None]
            assert np.array_equal(got.R, J[:, :len(rn)])
            assert np.array_equal(got.V, J[:, len(rn):])
    assert len(built) <= 1
