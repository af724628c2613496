"""`rvcal report`: the figure is written from full and from sparse result files."""
from pathlib import Path

import numpy as np
import yaml

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.cli import main as cli_main
from rvcal_ros.model import load_model
from rvcal_ros.output.report import write_report
from rvcal_ros.simulate import simulate_session

ROOT = Path(__file__).resolve().parents[1]
PNG = b'\x89PNG\r\n\x1a\n'


def _result_dict(full: bool) -> tuple[dict, np.ndarray]:
    model = load_model(ROOT / 'config' / 'rv3aj_paper.yaml')
    sim = simulate_session(model, n_poses=30, seed=2, n_gross=2)
    q = sim.hold_means()
    res = calibrate(model, q)
    params = {}
    for k in model.free:
        held = k in res.ident.held
        params[k] = {'nominal': model.get(k), 'calibrated': res.calibrated.get(k),
                     'std': None if held else res.std[k],
                     'status': 'held' if held else 'estimated'}
    data = {'rvcal_result': 1, 'model': res.calibrated.to_dict(), 'parameters': params,
            'poses': {'total': len(q), 'used': len(res.used),
                      'rejected': [r.index for r in res.rejected]},
            'residuals_mm': {'before_rms': res.rms_before, 'after_rms': res.rms_after,
                             'after_max': res.max_after}}
    if full:
        data['residuals_mm']['before_per_pose'] = res.residual_before.tolist()
        data['residuals_mm']['after_per_pose'] = res.residual_after.tolist()
        data['correlation'] = {'names': res.ident.estimated,
                               'matrix': res.correlation.tolist()}
        data['coverage'] = {'J2': {'min_deg': -40.0, 'max_deg': 120.0, 'fraction': 0.9}}
    return data, q


def _is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == PNG and path.stat().st_size > 20_000


def test_report_full(tmp_path):
    data, q = _result_dict(True)
    rfile = tmp_path / 'result.yaml'
    rfile.write_text(yaml.safe_dump(data))
    out = tmp_path / 'report.png'
    assert cli_main(['report', str(rfile), '--out', str(out), '--target-std', '0.05']) == 0
    assert _is_png(out)
    out2 = write_report(data, tmp_path / 'r2.png', session_q=q)      # session coverage
    assert _is_png(out2)


def test_report_sparse_result_degrades(tmp_path):
    data, _ = _result_dict(False)
    rfile = tmp_path / 'result.yaml'
    rfile.write_text(yaml.safe_dump(data))
    out = tmp_path / 'report.png'
    assert cli_main(['report', str(rfile), '--out', str(out)]) == 0
    assert _is_png(out)


def test_report_bad_file(tmp_path, capsys):
    bad = tmp_path / 'x.yaml'
    bad.write_text('a: 1\n')
    assert cli_main(['report', str(bad), '--out', str(tmp_path / 'o.png')]) == 2
    assert cli_main(['report', str(tmp_path / 'missing.yaml'), '--out', 'o.png']) == 2
    assert 'Traceback' not in capsys.readouterr().err
