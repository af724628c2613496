"""A real robot's default model is chosen on held-out evidence (issue 20)."""
import re

from rvcal_ros.model import load_model

from urdf_helpers import IMPORT, UR5E, run_cli


def test_import_models_the_compliance_and_lets_cross_validation_choose(tmp_path, capsys):
    out = tmp_path / 'ur.yaml'
    rc, _, err = run_cli(['import', str(UR5E), *IMPORT, '--out', str(out)], capsys)
    assert rc == 0, err
    m = load_model(out)
    assert m.prior_scale == 'auto'
    assert m.compliance is not None and len(m.compliance.joints) == 6
    plain = tmp_path / 'plain.yaml'
    rc, _, err = run_cli(['import', str(UR5E), *IMPORT, '--no-compliance', '--prior-scale',
                          '2', '--out', str(plain)], capsys)
    assert rc == 0, err
    p = load_model(plain)
    assert p.compliance is None and p.prior_scale == 2.0
    rc, _, err = run_cli(['import', str(UR5E), *IMPORT, '--prior-scale', '-1', '--out',
                          str(tmp_path / 'bad.yaml')], capsys)
    assert rc == 2 and '--prior-scale' in err and not (tmp_path / 'bad.yaml').exists()


def test_without_the_inertials_the_default_is_a_geometry_model_and_says_why(
        tmp_path, capsys):
    text = re.sub(r'(<link name="wrist_3_link">.*?)<inertial>.*?</inertial>', r'\1',
                  UR5E.read_text(), flags=re.S)
    src = tmp_path / 'no_inertial.urdf'
    src.write_text(text)
    out = tmp_path / 'm.yaml'
    rc, _, err = run_cli(['import', str(src), *IMPORT, '--out', str(out)], capsys)
    assert rc == 0, err
    m = load_model(out)
    assert m.compliance is None and m.prior_scale == 'auto'
    assert 'note: no compliance block (a geometry-only model)' in err and 'wrist_3_link' in err
    # asked for, it is still refused
    rc, _, err = run_cli(['import', str(src), *IMPORT, '--compliance', '--out',
                          str(tmp_path / 'c.yaml')], capsys)
    assert rc == 2 and not (tmp_path / 'c.yaml').exists()
