"""Tests of trms_afc.schema: the per-node schemas, validation, core mapping, YAML, table."""

from dataclasses import fields
import math
from pathlib import Path

import pytest
import yaml

from trms_afc.base.fields import ParamSpec
from trms_afc.base.fields import ranged_names
from trms_afc.base.fields import validate
from trms_afc.control import afc
from trms_afc.schema import interfaces
from trms_afc.schema import common
from trms_afc.schema import controller_parameters as cp
from trms_afc.schema import driver_parameters as dp
from trms_afc.schema import parameters
from trms_afc.schema import reference_parameters as rp
from trms_afc.control import pid

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize('node', sorted(parameters.SCHEMAS))
def test_schema_defaults_are_valid_and_names_unique(node):
    specs = parameters.SCHEMAS[node]
    names = [s.name for s in specs]
    assert len(names) == len(set(names))
    for s in specs:
        assert validate(s, s.default) is None
        assert s.description
        if s.min is not None:
            assert s.min <= s.default <= s.max
    parameters.CHECKS[node](common.defaults(specs))


@pytest.mark.parametrize('kind', common.CONTROLLERS)
def test_every_gain_field_declares_its_range(kind):
    cls = cp.GAIN_CLASSES[kind]
    missing = {f.name for f in fields(cls)} - set(ranged_names(cls))
    assert not missing, f'declare ranges for {kind} gains {sorted(missing)} with ranged()'


def test_gain_defaults_come_from_the_core():
    values = common.defaults(cp.CONTROLLER_PARAMS)
    assert cp.gains(values, 'afc') == afc.default_gains()
    assert cp.gains(values, 'pid') == pid.default_gains()
    assert values['afc.pitch.lam'] == afc.default_gains().pitch.lam
    assert values['pid.yaw.kp'] == pid.default_gains().yaw.kp


@pytest.mark.parametrize('kind', common.CONTROLLERS)
def test_gains_round_trip(kind):
    values = common.defaults(cp.CONTROLLER_PARAMS)
    g = cp.gains(values, kind)
    assert cp.gain_values(g, kind) == {k: v for k, v in values.items()
                                       if k.startswith(kind + '.')}
    values[f'{kind}.yaw.{fields(cp.GAIN_CLASSES[kind])[0].name}'] = 1.25
    round_trip = {**common.defaults(cp.CONTROLLER_PARAMS),
                  **cp.gain_values(cp.gains(values, kind), kind)}
    assert cp.gains(round_trip, kind) == cp.gains(values, kind)


@pytest.mark.parametrize('node', sorted(parameters.SCHEMAS))
def test_core_accepts_every_value_the_schema_accepts(node):
    """At each end of every range the core's own validation must agree with the schema."""
    specs = parameters.SCHEMAS[node]
    base = common.defaults(specs)
    for s in specs:
        candidates = [v for v in (s.min, s.max) if v is not None] + list(s.choices)
        for value in candidates:
            value = s.type(value)
            reason = common.reject_reason(specs, base, {s.name: value}, parameters.CHECKS[node])
            assert reason is None, (s.name, value)


def test_validate_reasons():
    lam = common.find(cp.CONTROLLER_PARAMS, 'afc.pitch.lam')
    assert 'type float' in validate(lam, 2)
    assert 'type float' in validate(lam, 'x')
    assert 'finite' in validate(lam, math.nan)
    assert 'minimum' in validate(lam, -1.0)
    assert 'maximum' in validate(lam, 1e9)
    kind = common.find(cp.CONTROLLER_PARAMS, 'controller')
    assert 'not one of' in validate(kind, 'lqr')
    counts = common.find(dp.DRIVER_PARAMS, 'sensing.counts_per_rev')
    assert 'type int' in validate(counts, True)
    assert validate(counts, 1024) is None
    ideal = common.find(dp.DRIVER_PARAMS, 'sensing.ideal')
    assert 'type bool' in validate(ideal, 1)


def test_reject_reason_uses_the_core_check():
    specs = rp.REFERENCE_PARAMS
    values = common.defaults(specs)
    assert common.reject_reason(specs, values, {'pitch.kind': 'sine'}, rp.check_reference) is None
    assert 'not a parameter' in common.reject_reason(specs, values, {'nope': 1.0})

    def strict(v):
        raise ValueError('core says no')
    assert common.reject_reason(specs, values, {'pitch.period': 3.0}, strict) == 'core says no'


def test_the_rest_tolerance_must_stay_below_the_jump_the_fault_check_allows():
    # Taking the zero again moves an angle by up to hardware.rest_tolerance in one tick.
    specs = dp.DRIVER_PARAMS
    values = common.defaults(specs)

    def reason(**changes):
        changes = {k.replace('__', '.'): v for k, v in changes.items()}
        return common.reject_reason(specs, values, changes, dp.check_driver)

    # 500 Hz, 10 rad/s: one tick allows 0.02 rad plus the margin.
    assert reason(fault__jump_margin=0.0) is None
    assert reason(fault__jump_margin=0.0, rate_hz=1000.0) == (
        'hardware.rest_tolerance (0.01 rad) must be below the jump of one tick the fault '
        'check allows, fault.jump_margin + fault.max_rate / rate_hz (0.01 rad)')
    assert reason(fault__jump_margin=0.001, rate_hz=1000.0) is None
    assert reason(hardware__rest_tolerance=0.04, fault__jump_margin=0.01,
                  fault__max_rate=1.0).startswith('hardware.rest_tolerance (0.04 rad)')


def test_a_spec_whose_default_is_invalid_fails_at_once():
    with pytest.raises(ValueError, match='schema default rejected'):
        ParamSpec('x', float, 5.0, 0.0, 1.0, description='x')
    with pytest.raises(TypeError):
        ParamSpec('x', list, [], description='x')


def test_core_objects_from_values():
    driver = common.defaults(dp.DRIVER_PARAMS)
    driver['wind.mean_speed'] = 2.0
    assert dp.wind_params(driver).mean_speed == 2.0
    assert dp.sensing_params(driver).counts_per_rev == 4096
    assert dp.plant_params(driver).u_limit == driver['u_limit']
    g = dp.gust(driver, 3.0)
    assert (g.time, g.speed) == (3.0, driver['gust.speed'])
    j = dp.jerk(driver, 4.0)
    assert (j.time, j.duration) == (4.0, driver['jerk.duration'])
    ref = common.defaults(rp.REFERENCE_PARAMS)
    assert rp.reference_spec(ref, 'yaw') == rp.DEFAULT_REFERENCES['yaw']


def test_committed_yaml_equals_rendered_schema():
    committed = (REPO / 'config' / 'trms_afc.yaml').read_text()
    assert committed == parameters.render_yaml(), \
        'regenerate: python -m trms_afc.schema.parameters --yaml > config/trms_afc.yaml'


def test_yaml_holds_every_parameter_with_its_default_and_type():
    doc = yaml.safe_load(parameters.render_yaml())
    for node, specs in parameters.SCHEMAS.items():
        section = doc[f'/**/{node}']['ros__parameters']
        for s in specs:
            value = section
            for part in s.name.split('.'):
                value = value[part]
            assert value == s.default and type(value) is s.type, s.name


@pytest.mark.parametrize('value, text', [(1.0, '1.0'), (1e-05, '1.0e-05'), (0.001, '0.001'),
                                         (3, '3'), (True, 'true'), ('afc', "'afc'")])
def test_format_value(value, text):
    assert parameters.format_value(value) == text


def test_markdown_table_lists_every_interface():
    table = parameters.render_markdown_table()
    assert table.startswith(parameters.TABLE_BEGIN)
    assert table.rstrip().endswith(parameters.TABLE_END)
    for specs in parameters.SCHEMAS.values():
        for s in specs:
            assert f'`{s.name}`' in table
    for t in interfaces.TOPICS:
        assert f'`{t.name}`' in table
    for s in interfaces.SERVICES:
        assert f'`{s.name}`' in table


def test_readme_table_is_current():
    readme = REPO / 'README.md'
    text = readme.read_text()
    assert parameters.TABLE_BEGIN in text and parameters.TABLE_END in text, \
        'README lost its table markers'
    start = text.index(parameters.TABLE_BEGIN)
    end = text.index(parameters.TABLE_END) + len(parameters.TABLE_END)
    assert text[start:end] + '\n' == parameters.render_markdown_table(), \
        'paste the output of: python -m trms_afc.schema.parameters --markdown'


def test_cli_prints_yaml_and_markdown(capsys):
    assert parameters.main(['--yaml']) == 0
    assert capsys.readouterr().out == parameters.render_yaml()
    assert parameters.main(['--markdown']) == 0
    assert capsys.readouterr().out == parameters.render_markdown_table()


def test_live_settings_build_only_what_changed():
    values = common.defaults(dp.DRIVER_PARAMS)
    values.update({'slew_rate': 50.0, 'wind.mean_speed': 2.0, 'soft_limits.yaw_max': 1.5})
    settings = dp.live_settings(values, {'slew_rate', 'wind.mean_speed', 'soft_limits.yaw_max'})
    assert settings['slew_rate'] == 50.0
    assert settings['wind'].mean_speed == 2.0
    assert settings['soft_limits'].yaw[1] == 1.5
    assert all(settings[k] is None for k in ('command_timeout', 'max_catch_up', 'fault_limits',
                                             'sensing'))
    assert all(v is None for v in dp.live_settings(values, {'rate_hz'}).values())
