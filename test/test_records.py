"""Check reading trms_tune records back: partial records, and what is wrong with a bad one."""

import json
from pathlib import Path

import pytest

from trms_afc.simulation.records import read_record


def test_a_partial_record_gives_its_gains_as_floats(tmp_path):
    path = tmp_path / 'r.json'
    path.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': 3}}, 'cost': 0.2}}))
    assert read_record(path) == {'pid': {'pitch': {'kp': 3.0}}}


@pytest.mark.parametrize('text', ['[1, 2]', '{"pid": {}}', '{"pid": {"gains": 3}}',
                                  '{"pid": {"gains": {"pitch": {"kp": "x"}}}}', 'not json'])
def test_what_is_not_a_record_is_named(tmp_path, text):
    path = tmp_path / 'r.json'
    path.write_text(text)
    with pytest.raises(ValueError, match='not a trms_tune record') as err:
        read_record(path)
    assert str(path) in str(err.value)
    with pytest.raises(ValueError, match='not a trms_tune record'):
        read_record(tmp_path / 'missing.json')


def test_every_afc_record_in_docs_says_its_rotor_lead_and_windup_share():
    # A gain a record lacks is the shipped one: a record made before the rotor lead and
    # windup_share existed must say rotor_lead 0 and windup_share 1, the controller it was
    # made with, or it would fly with the shipped ones.
    docs = Path(__file__).resolve().parent.parent / 'docs'
    records = sorted(docs.glob('*.json'))
    checked = 0
    for path in records:
        afc = read_record(path).get('afc', {})
        for axis, gains in afc.items():
            assert 'rotor_lead' in gains, f'{path.name}: afc.{axis}'
            assert 'windup_share' in gains, f'{path.name}: afc.{axis}'
            checked += 1
    assert checked >= 20


def test_every_pid_record_in_docs_says_its_windup_share_and_rotor_lead():
    # As above: PID records made before its windup_share and lead existed say 1 and 0, the
    # PID they were made with, or they would fly with the shipped share (0.5) and lead.
    docs = Path(__file__).resolve().parent.parent / 'docs'
    checked = 0
    for path in sorted(docs.glob('*.json')):
        for axis, gains in read_record(path).get('pid', {}).items():
            assert 'windup_share' in gains, f'{path.name}: pid.{axis}'
            assert 'rotor_lead' in gains, f'{path.name}: pid.{axis}'
            checked += 1
    assert checked >= 40
