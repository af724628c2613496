"""The calibration summary a technician reads: the figures first, null directions by kind."""
import numpy as np
import pytest

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import load_model
from rvcal_ros.output.result import format_result, null_direction_kinds, result_to_dict
from rvcal_ros.simulate import simulate_session

from conftest import ROOT

UR5E = ROOT / 'config' / 'ur5e.yaml'


@pytest.fixture(scope='module')
def ur5e_result():
    """Return a UR5e `free: auto` calibration from 40 simulated poses (rank 22 of 66)."""
    model = load_model(UR5E)
    sim = simulate_session(model, 40, seed=2, rate_hz=20.0, hold_s=0.5)
    res = calibrate(model, sim.hold_means())
    return result_to_dict(res, target_accuracy=0.1)


def test_the_summary_leads_with_residual_accuracy_and_verdict(ur5e_result):
    lines = format_result(ur5e_result).splitlines()
    assert lines[0].startswith('residual RMS:')
    assert lines[1].startswith('predicted distance error')
    assert lines[2].startswith('verdict: ')     # line 3 says it in words
    assert lines[3].startswith('poses: 40 of 40 used')


def test_null_directions_are_grouped_by_kind_and_counted(ur5e_result):
    ident = ur5e_result['identifiability']
    labels = ident['unidentifiable_labels']
    assert len(labels) == 44
    text = format_result(ur5e_result)
    assert 'not separable:' not in text and '  held at nominal:' not in text
    # counted independently: every fixed-joint-against-the-tool label, whichever joint
    fixed = sum(1 for lab in labels if lab.startswith('fixed joint ')
                and lab.endswith(': its origin against tool'))
    assert fixed >= 2
    assert f'    fixed joint <joint>: its origin against tool: {fixed}' in text.splitlines()
    kinds = [ln for ln in text.splitlines() if ln.startswith('    ') and ln[4] != ' '
             and ln.rsplit(': ', 1)[-1].isdigit()]
    assert sum(int(ln.rsplit(': ', 1)[1]) for ln in kinds) == len(labels)
    assert len(kinds) <= 12                   # kinds, not one line per direction
    assert 'act on: nothing' in text           # free: auto chose what to hold
    # the held parameters are summarised, the estimated ones listed
    est = [n for n, e in ur5e_result['parameters'].items() if e['status'] == 'estimated']
    assert all(f'{n} [' in text for n in est)
    assert '44 more free parameters held at nominal' in text
    assert len(text.splitlines()) < 50         # was 120: 66 rows, 44 directions


def test_verbose_lists_every_direction_and_parameter(ur5e_result):
    text = format_result(ur5e_result, verbose=True)
    ident = ur5e_result['identifiability']
    assert text.count('  not separable: ') == len(ident['unidentifiable'])
    assert all(f'{n} [' in text for n in ur5e_result['parameters'])
    assert ', '.join(ident['held']) in text


def test_kinds_group_labels_they_have_never_seen():
    """A new measurement type's labels group by their text, names masked."""
    labels = ['the sensor frame absorbs J1 offset', 'the sensor frame absorbs J2 offset',
              'frame.x against pivot.x', 'frame.y against pivot.y', 'something new',
              'the sensor frame absorbs J1 offset']
    kinds = null_direction_kinds(labels, ['J1', 'J2'], ['pivot.x', 'pivot.y', 'frame.x',
                                                        'frame.y'])
    assert kinds == [('the sensor frame absorbs <joint> offset', 3),
                     ('<parameter> against <parameter>', 2), ('something new', 1)]
    # names are matched whole: J1 is not inside J10, nor a joint inside a parameter name
    assert null_direction_kinds(['J10 moved', 'J1.d and J1'], ['J1'], ['J1.d']) == \
        [('J10 moved', 1), ('J1.d and J1', 1)]


def test_an_explicit_free_list_names_what_to_act_on(paper11_model):
    sim = simulate_session(paper11_model, 30, seed=3, rate_hz=20.0, hold_s=0.5)
    d = result_to_dict(calibrate(paper11_model, sim.hold_means()))
    text = format_result(d)
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith('  act on: your free list'))
    assert 'rotation about J1 axis' in lines[k + 1] and 'held pivot.y' in lines[k + 1]
    assert 'J1.theta_offset' in lines[k + 1]
    # held rows stay in the table when there are few (the paper's Table 3 layout)
    assert any(ln.startswith('pivot.y [mm]') and ln.rstrip().endswith('held')
               for ln in lines)
    assert np.isfinite(d['residuals_mm']['after_rms'])
