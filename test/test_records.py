"""Check reading trms_tune records back: partial records, and what is wrong with a bad one."""

import json

import pytest

from trms_afc.simulation.records import read_record


def test_a_partial_record_gives_its_gains_as_floats(tmp_path):
    path = tmp_path / 'r.json'
    path.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': 3}}, 'cost': 0.2}}))
    assert read_record(path) == {'pid': {'pitch': {'kp': 3.0}}}


def test_an_afc_record_without_the_rotor_lead_flies_without_it(tmp_path):
    old, new = tmp_path / 'round4.json', tmp_path / 'round10.json'
    old.write_text(json.dumps({'afc': {'gains': {'pitch': {'lam': 2.9}}}}))
    new.write_text(json.dumps({'afc': {'gains': {'yaw': {'lam': 2.9, 'rotor_lead': 0.4}}}}))
    assert read_record(old) == {'afc': {'pitch': {'lam': 2.9, 'rotor_lead': 0.0}}}
    assert read_record(new) == {'afc': {'yaw': {'lam': 2.9, 'rotor_lead': 0.4}}}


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
