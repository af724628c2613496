import pytest
import yaml

from rvcal_ros.model import ModelError, load_model, model_from_dict

from conftest import PAPER, SIX


def base():
    return yaml.safe_load(PAPER.read_text())


def test_paper_model_matches_table2(paper_model):
    m = paper_model
    assert m.convention == 'mdh'
    assert m.joint_names == ['J1', 'J2', 'J3', 'J4', 'J5']
    assert m.get('J1.d') == 300.0 and m.get('J2.a') == 115.0 and m.get('J2.alpha') == -90.0
    assert m.get('J3.a') == 100.0 and m.get('J4.a') == 250.0 and m.get('J5.alpha') == -90.0
    assert list(m.tool) == [0.0, 0.0, 280.0] and list(m.pivot) == [417.0, 0.0, 30.0]
    assert m.bar_length == 307.9 and len(m.free) == 11


def test_round_trip_through_yaml(paper_model, six_model, tmp_path):
    for m in (paper_model, six_model):
        p = tmp_path / f'{m.name}.yaml'
        m.save(p)
        back = load_model(p)
        assert back.param_names() == m.param_names()
        assert (back.vector == m.vector).all() and back.free == m.free
    assert load_model(SIX).convention == 'dh'


@pytest.mark.parametrize('mutate, words', [
    (lambda d: d.update(colour='red'), "unknown key 'colour'"),
    (lambda d: d['joints'][1].update(lenght=3), 'joints[1].lenght'),
    (lambda d: d.update(free=['J9.a']), "'J9.a'"),
    (lambda d: d.update(free=['J2.q']), "'J2.q'"),
    (lambda d: d['joints'][0].update(d='tall'), 'J1.d must be a number'),
    (lambda d: d.update(convention='xyz'), 'convention'),
    (lambda d: d.pop('bar_length'), 'bar_length'),
    (lambda d: d.update(bar_length=-1), 'bar_length must be positive'),
    (lambda d: d['joints'][2].update(limits=[10, 0]), 'J3.limits'),
    (lambda d: d.update(uncertainty={'pivot.w': 1}), "'pivot.w'"),
    (lambda d: d.update(rvcal_model=7), 'rvcal_model'),
    (lambda d: d['pivot'].update(w=1), 'pivot.w'),
])
def test_bad_models_name_the_key(mutate, words):
    d = base()
    mutate(d)
    with pytest.raises(ModelError, match=None) as e:
        model_from_dict(d, 'm.yaml')
    assert words in str(e.value)


def test_not_yaml_and_missing(tmp_path):
    p = tmp_path / 'bad.yaml'
    p.write_text('joints: [\n  - {name: J1\n')
    with pytest.raises(ModelError, match='not valid YAML'):
        load_model(p)
    with pytest.raises(ModelError, match='not found'):
        load_model(tmp_path / 'nope.yaml')
    p.write_bytes(b'\xff\xfe\x00garbage')
    with pytest.raises(ModelError):
        load_model(p)
