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
    # the paper's 11 parameters but pivot.y, which distances cannot tell from J1's offset
    assert m.bar_length == 307.9 and len(m.free) == 10 and 'pivot.y' not in m.free


def test_round_trip_through_yaml(paper_model, six_model, tmp_path):
    for m in (paper_model, six_model):
        p = tmp_path / f'{m.name}.yaml'
        m.save(p)
        back = load_model(p)
        assert back.layout.names == m.layout.names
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


def _setups_model():
    d = base()
    del d['pivot'], d['bar_length']
    d['bars'] = {'short': 307.9, 'long': 400.0}
    d['setups'] = [{'name': 'A', 'pivot': {'x': 417, 'y': 0, 'z': 30}, 'bar': 'short'},
                   {'name': 'B', 'pivot': {'x': 150, 'y': 300, 'z': 250}, 'bar': 'long'}]
    d['free'] = ['J2.a', 'A.pivot.x', 'B.pivot.z', 'bar.long']
    d['uncertainty'] = {'bar.short': 0.01, 'A.pivot.y': 0.05}
    return d


def test_setups_and_bars_are_parameters():
    m = model_from_dict(_setups_model(), 'm.yaml')
    assert m.setup_names == ['A', 'B'] and m.n_setups == 2
    assert m.get('B.pivot.y') == 300 and m.get('bar.long') == 400
    assert list(m.pivot_of(1)) == [150, 300, 250] and m.bar_of(0) == 307.9
    assert 'pivot.x' not in m.layout and 'bar_length' not in m.layout
    back = model_from_dict(m.to_dict(), 'again')
    assert back.layout.names == m.layout.names and back.free == m.free
    assert list(model_from_dict(base(), 'm').layout.names)[-4:] == \
        ['pivot.x', 'pivot.y', 'pivot.z', 'bar_length']     # one placement as before


@pytest.mark.parametrize('mutate, words', [
    (lambda d: d['setups'][1].update(bar='medium'), "bar 'medium' is not in bars"),
    (lambda d: d['bars'].update(spare=250.0), "bar 'spare' is used by no setup"),
    (lambda d: d['setups'][1].update(name='A'), "'A' is used twice"),
    (lambda d: d['setups'][0].update(name='A.1'), 'without dots'),
    (lambda d: d.update(pivot={'x': 1}), 'pivot cannot be given with setups'),
    (lambda d: d['bars'].update(short=-3), 'bar.short must be positive'),
    (lambda d: d['setups'][0].pop('pivot'), 'setup A has no pivot'),
    (lambda d: d.update(free=['pivot.x']), "'pivot.x'"),
    (lambda d: d['setups'][0].update(cups={'pivot': {'axis': [0, 0, 0]}}), 'must not be zero'),
    (lambda d: d['setups'][0].update(cups={'pivot': {'axis': [0, 0, 1], 'tilt_deg': 0}}),
     'tilt_deg must be in'),
])
def test_bad_setups_name_the_problem(mutate, words):
    d = _setups_model()
    mutate(d)
    with pytest.raises(ModelError) as e:
        model_from_dict(d, 'm.yaml')
    assert words in str(e.value)


@pytest.mark.parametrize('joint, words', [
    ({'name': 'j', 'type': 'floating'}, 'floating and planar joints are not supported'),
    ({'name': 'j', 'type': 'revolute', 'axis': [0, 0, 0]}, 'j.axis must not be zero'),
    ({'name': 'j', 'type': 'revolute', 'xyz': [1, 2]}, 'j.xyz must be a list of three'),
    ({'name': 'j', 'type': 'fixed', 'axis': [0, 0, 1]}, 'fixed joint: it takes no axis'),
    ({'name': 'j', 'type': 'prismatic', 'theta_offset': 1, 'limits': [0, 1]},
     'its encoder zero is offset, not theta_offset'),
    ({'name': 'j', 'type': 'prismatic'}, 'limits is required for a prismatic joint'),
])
def test_bad_urdf_joints_name_the_problem(joint, words):
    d = {'rvcal_model': 1, 'convention': 'urdf', 'joints': [joint],
         'pivot': {'x': 1}, 'bar_length': 100}
    with pytest.raises(ModelError) as e:
        model_from_dict(d, 'm.yaml')
    assert words in str(e.value)
