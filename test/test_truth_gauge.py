"""
``calibrate --true-model`` on a ``free: auto`` model compares the truth in the fit's gauge.

What the instrument cannot see the fit held at nominal; the truth, moved into that gauge
(its held parameters set to the fit's, the rest refitted to its noiseless measurements),
differs from the fit by the fit's own scatter, not by the gauge (pivot.y "+10.3 mm" with
a std of 0.038 mm before).
"""
import re

from rvcal_ros.cli import main

from conftest import ROOT

ROW = re.compile(r'^(\S+) \[(mm|deg)\]\s+(-?[\d.]+)\s+(-?[\d.]+)\s+([-+][\d.]+)\s+([\d.]+)'
                 r'\s+(-?[\d.]+)\s+([-+][\d.]+)$')


def test_true_model_errors_of_a_free_auto_fit_are_its_scatter(tmp_path, capsys):
    model, S, truth = tmp_path / 'ur.yaml', tmp_path / 'S.csv', tmp_path / 'truth.yaml'
    assert main(['import', str(ROOT / 'config' / 'ur5e.urdf'), '--base', 'base_link',
                 '--tip', 'tool0', '--ball', '0,0,120', '--pivot', '500,-200,80', '--bar',
                 '400', '--out', str(model)]) == 0
    assert main(['simulate', '--model', str(model), '--out', str(S), '--poses', '60',
                 '--seed', '2', '--truth-out', str(truth)]) == 0
    capsys.readouterr()
    assert main(['calibrate', str(S), '--model', str(model), '--true-model', str(truth)]) == 0
    out = capsys.readouterr().out
    rows = [m.groups() for m in map(ROW.match, out.splitlines()) if m]
    assert len(rows) >= 20
    z = {name: abs(float(err)) / float(std) for name, _, _, _, _, std, _, err in rows}
    assert max(z.values()) < 5, sorted(z.items(), key=lambda kv: -kv[1])[:3]
    assert "the truth in the fit's gauge" in out
