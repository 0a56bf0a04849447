"""Tests of the experiments command, the shipped tuned gains and the paper suite."""

import json
import math
from pathlib import Path
from dataclasses import replace

import numpy as np
import pytest

from trms_afc.simulation import experiments
from trms_afc.simulation import closed_loop
from trms_afc.simulation import tuning
from trms_afc.control.reference import ReferenceSpec
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate
from trms_afc.physics.wind import WindParams
from trms_afc.control import pid
from trms_afc.physics import plant_file
from trms_afc.physics.plant import make_params


def _suite_by_name():
    return {sc.name: sc for sc in experiments.paper_suite()}


def test_paper_suite_has_every_test():
    names = set(_suite_by_name())
    for test, kind in (('test1', 'sine'), ('test2', 'triangle'), ('test3', 'square')):
        assert len([n for n in names if n.startswith(f'{test}_{kind}')]) >= 2
    assert {'test4_step_wind', 'test4_sine_wind', 'test4_triangle_wind',
            'test5_jerk'} <= names
    for name in experiments.PAPER_TABLE3:
        sc = _suite_by_name()[name]
        assert sc.wind_enabled and sc.wind.mean_speed == pytest.approx(3.8)
        assert set(sc.controllers) == {'afc', 'pid'}
        assert not sc.sensing.ideal


def test_closed_loop_step_settles_within_band():
    """With the shipped AFC gains and rig sensing, a step settles within 0.02 rad."""
    sc = Scenario(name='settle', duration=25.0, controllers=['afc'],
                  reference_pitch=ReferenceSpec('step', 0.25, 100.0, 0.0, 1.0),
                  reference_yaw=ReferenceSpec('step', 0.5, 100.0, 0.0, 1.0), seed=3)
    s = simulate(sc, 'afc').series
    late = s['t'] > 15.0
    assert np.max(np.abs(s['pitch'][late] - 0.25)) < 0.02
    assert np.max(np.abs(s['yaw'][late] - 0.5)) < 0.02


def test_afc_beats_pid_under_wind():
    """On a shortened Test 4 step scenario (not a tuning scenario) the AFC has lower RMSE."""
    sc = replace(_suite_by_name()['test4_step_wind'], duration=30.0)
    afc_m = simulate(sc, 'afc').metrics
    pid_m = simulate(sc, 'pid').metrics
    assert afc_m['finite'] and pid_m['finite']
    assert afc_m['max_abs_u'] <= sc.u_limit
    assert afc_m['rmse'] < pid_m['rmse']


def test_command_writes_results(tmp_path):
    scen = tmp_path / 'scen.yaml'
    scen.write_text('name: tiny\nduration: 2.0\nwind: {enabled: true}\n'
                    'reference: {pitch: {kind: sine, amplitude: 0.1, period: 4}}\n')
    out = tmp_path / 'out'
    assert experiments.main([str(scen), '--out', str(out), '--workers', '1']) == 0
    doc = json.loads((out / 'results.json').read_text())
    runs = {(r['scenario'], r['controller']) for r in doc['runs']}
    assert runs == {('tiny', 'afc'), ('tiny', 'pid')}
    for r in doc['runs']:
        assert set(r['metrics']) >= {'rmse_pitch', 'rmse_yaw', 'rmse', 'max_error', 'energy',
                                     'saturation_main', 'saturation_tail'}
    row = doc['table3'][0]
    assert row['scenario'] == 'tiny'
    by_kind = {r['controller']: r['metrics'] for r in doc['runs']}
    # The sine starts at its zero crossing from rest: the blend makes a shaping lag.
    assert row['shaping_rmse'] == by_kind['afc']['rmse_shaping'] > 0.0
    assert by_kind['pid']['rmse_shaping'] == by_kind['afc']['rmse_shaping']
    assert row['ratio_if_exact'] == pytest.approx(row['shaping_rmse'] / row['pid_rmse_raw'])
    assert (out / 'tiny.png').stat().st_size > 1000
    assert '| tiny | AFC |' in (out / 'results.md').read_text()


def test_bad_scenario_fails_before_running(tmp_path, monkeypatch, capsys):
    good = tmp_path / 'a_good.yaml'
    good.write_text('name: good\nduration: 2.0\n')
    bad = tmp_path / 'b_bad.yaml'
    bad.write_text('name: bad\nwind: {mean_speed: 42.0}\n')
    calls = []
    monkeypatch.setattr(experiments, 'simulate', lambda *a, **k: calls.append(a))
    assert experiments.main([str(tmp_path), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err
    assert 'wind.mean_speed' in err and '[0, 10]' in err
    assert calls == []
    assert not (tmp_path / 'o').exists()


def test_tuning_objective_and_vector_round_trip():
    base = closed_loop.afc.default_gains()
    vec = tuning.gains_to_vector('afc', base)
    assert set(vec) == {f'{a}.{k}' for a in tuning.AXES for k in tuning.SPACE['afc']}
    changed = tuning.vector_to_gains('afc', base, dict(vec, **{'yaw.beta': 0.42}))
    assert changed.yaw.beta == 0.42 and changed.pitch == base.pitch
    short = [replace(sc, duration=3.0) for sc in tuning.tuning_scenarios()]
    cost = tuning.objective('pid', closed_loop.pid.default_gains(), short)
    assert 0.0 < cost < 10.0


def test_tuning_scenarios_differ_from_table3_overload_monte_carlo_and_validation():
    from trms_afc.simulation import monte_carlo
    suite = _suite_by_name()
    held_out = tuning.validation_scenarios()
    mc_seeds = set()
    for sc in suite.values():
        if sc.monte_carlo_variants:
            mc_seeds |= set(monte_carlo.draw_variants(sc.monte_carlo_variants,
                                                      sc.monte_carlo_spread, sc.seed).seeds)
    training = tuning.tuning_scenarios(with_gust=True)
    assert [sc.name for sc in training[:-1]] == [sc.name for sc in tuning.tuning_scenarios()]
    assert training[-1].wind.gusts
    for sc in training:
        assert sc.name not in suite
        assert sc.wind.mean_speed != WindParams().mean_speed
        assert sc.seed not in mc_seeds
        for other in [suite[n] for n in experiments.PAPER_TABLE3] + held_out + [
                s for s in suite.values() if s.name.startswith('overload')]:
            assert sc.seed != other.seed
            assert sc.reference_pitch != other.reference_pitch


def test_lane_costs_charge_diverged_candidates():
    m = {'rmse_raw': np.array([0.1, 0.1, 0.1, 0.1, 0.1]),
         'saturation_main': np.array([0.2, 0.0, 0.0, 0.0, 0.0]),
         'saturation_tail': np.array([0.0, 0.4, 0.0, 0.0, 0.0]),
         'control_variation': np.array([10.0, 0.0, 0.0, 0.0, 0.0]),
         'finite': np.array([True, True, False, True, True]),
         'max_error_raw': np.array([0.5, 0.5, 0.5, 2.5, 0.5]),
         'max_abs_u': np.array([2.5, 2.5, 2.5, 2.5, 2.6])}
    cost = tuning.lane_costs(m, 2.5)
    assert cost[0] == pytest.approx(0.1 + 0.05 * 0.2 + 1e-4 * 10.0)
    assert cost[1] == pytest.approx(0.1 + 0.05 * 0.4)
    # not finite, an error past 2 rad, a voltage past the limit: diverged, as in the MC
    assert list(cost[2:]) == [tuning.DIVERGED_COST] * 3


def test_evaluate_a_population_equals_one_objective_per_candidate():
    base = closed_loop.pid.default_gains()
    short = [replace(sc, duration=2.0) for sc in tuning.tuning_scenarios()[:2]]
    row = [tuning.gains_to_vector('pid', base)[k] for k in tuning.keys('pid')]
    rows = np.array([row, [v * 1.3 for v in row], [v * 0.7 for v in row]])
    costs = tuning.evaluate('pid', base, rows, short, chunks=2)
    for r, c in zip(rows, costs):
        gains = tuning.vector_to_gains('pid', base, dict(zip(tuning.keys('pid'), r)))
        assert c == pytest.approx(tuning.objective('pid', gains, short), rel=1e-9)


def test_the_windup_shares_are_searched_on_their_own_scale_when_asked():
    assert tuning.keys('pid') == [k for k in tuning.keys('pid', with_share=True)
                                  if not k.endswith('.windup_share')]
    names = tuning.keys('pid', with_share=True)
    assert names[4] == 'pitch.windup_share' and names[-1] == 'yaw.windup_share'
    box = tuning.search_box('pid', names)
    assert box[4] == (0.0, 1.0, False) and box[0] == (*tuning.SPACE['pid']['kp'], True)
    on_log = np.array([lg for _, _, lg in box])
    x = np.array([[math.log(2.0)] * 4 + [0.0] + [math.log(3.0)] * 4 + [0.7]])
    assert tuning.gain_values(x, on_log)[0] == pytest.approx([2.0] * 4 + [0.0]
                                                             + [3.0] * 4 + [0.7])
    # the share a candidate carries is the one its lane flies
    base = closed_loop.pid.default_gains()
    short = [replace(sc, duration=6.0) for sc in tuning.tuning_scenarios()[:1]]
    row = tuning.gains_to_vector('pid', base, with_share=True)
    rows = np.array([[dict(row, **{'pitch.windup_share': share})[k] for k in names]
                     for share in (0.0, 1.0)])
    costs = tuning.evaluate('pid', base, rows, short, chunks=1, names=names)
    assert costs[0] != costs[1]
    for r, c in zip(rows, costs):
        gains = tuning.vector_to_gains('pid', base, dict(zip(names, r)))
        assert c == pytest.approx(tuning.objective('pid', gains, short), rel=1e-3)


def test_trms_tune_with_windup_share_records_what_it_searched(tmp_path):
    out = tmp_path / 't.json'
    assert tuning.main(['--controller', 'pid', '--generations', '1', '--duration', '0.5',
                        '--workers', '1', '--with-windup-share', '--out', str(out)]) == 0
    record = json.loads(out.read_text())['pid']
    assert record['searched'] == tuning.keys('pid', with_share=True)
    assert record['candidates_per_generation'] == tuning.POPSIZE['pid'] * 10
    for axis in tuning.AXES:
        assert 0.0 <= record['gains'][axis]['windup_share'] <= 1.0


def test_trms_tune_with_rotor_lead_searches_the_pids_lead_lag(tmp_path, capsys):
    out = tmp_path / 't.json'
    assert tuning.main(['--controller', 'pid', '--generations', '1', '--duration', '0.5',
                        '--workers', '1', '--with-rotor-lead', '--min-damping', '0.0',
                        '--out', str(out)]) == 0
    record = json.loads(out.read_text())['pid']
    assert record['searched'] == tuning.keys('pid', with_lead=True)
    assert 'pitch.rotor_lead_filter' in record['searched']
    assert record['candidates_per_generation'] == tuning.POPSIZE['pid'] * 12
    for axis in tuning.AXES:
        for name, (lo, hi) in tuning.PID_LEAD_SPACE.items():
            assert lo <= record['gains'][axis][name] <= hi
    with pytest.raises(SystemExit):
        tuning.main(['--controller', 'afc', '--with-rotor-lead'])
    assert 'needs --controller pid' in capsys.readouterr().err
    with pytest.raises(ValueError, match='with_lead'):
        tuning.keys('afc', with_lead=True)


def test_oscillation_finds_a_sustained_one():
    t = np.arange(0.0, 40.0, 0.002)
    s = {'t': t, 'raw_pitch': np.zeros_like(t), 'pitch': 0.05 * np.sin(2 * np.pi * 0.6 * t),
         'raw_yaw': np.zeros_like(t), 'yaw': 0.001 * np.sin(2 * np.pi * 0.05 * t)}
    osc = tuning.oscillation(s, 'pitch')
    assert osc['peak_hz'] == pytest.approx(0.6, abs=0.03)
    assert osc['band_rms'] == pytest.approx(0.05 / np.sqrt(2), rel=0.05)
    assert tuning.oscillation(s, 'yaw')['band_rms'] < 1e-4
    short = {k: v[t < 5.0] for k, v in s.items()}    # nothing after the settling time
    assert all(math.isnan(v) for v in tuning.oscillation(short, 'pitch').values())


def test_trms_tune_runs_end_to_end(tmp_path):
    out = tmp_path / 't.json'
    assert tuning.main(['--controller', 'pid', '--generations', '1', '--duration', '1.0',
                        '--workers', '1', '--out', str(out)]) == 0
    record = json.loads(out.read_text())['pid']
    assert record['evaluations'] == 2 * record['candidates_per_generation']
    assert record['cost'] <= record['start_cost'] + 1e-12
    assert {v['scenario'] for v in record['validation']} == {
        sc.name for sc in tuning.validation_scenarios()}


def test_trms_tune_can_start_from_a_uniform_draw_over_the_box(tmp_path):
    out = tmp_path / 't.json'
    assert tuning.main(['--controller', 'pid', '--generations', '1', '--duration', '0.5',
                        '--workers', '1', '--start-from', 'uniform', '--out', str(out)]) == 0
    record = json.loads(out.read_text())['pid']
    assert record['start_from'] == 'uniform'
    assert record['evaluations'] == 2 * record['candidates_per_generation']
    # the best of a draw that does not contain the shipped gains is not them
    assert record['gains'] != {axis: dict(getattr(tuning.DEFAULTS['pid'](), axis).__dict__)
                               for axis in tuning.AXES}
    for axis in tuning.AXES:
        for name, (lo, hi) in tuning.SPACE['pid'].items():
            assert lo <= record['gains'][axis][name] <= hi
    with pytest.raises(ValueError, match='start_from'):
        tuning.tune('pid', generations=1, start_from='random')


# The shipped PID without its rotor lead: the gains these PIDs of rounds 5 and 6 flew with
# (``tuning.keys`` has no lead, so the lead comes from the base).
LEADLESS = pid.without_lead(pid.default_gains())


def test_a_pid_whose_pitch_loop_is_too_little_damped_pays_for_it():
    from trms_afc.physics.plant import PRESETS
    from trms_afc.simulation import linear
    names = tuning.keys('pid')
    # round 5's PID (docs/tuning_round5_shipped.json): linearly unstable near hover
    round5 = pid.PidAxisGains(kp=1.18, ki=66.6, kd=18.6, derivative_cutoff_hz=5.98)
    cycling = tuning.gains_to_vector('pid', replace(pid.default_gains(), pitch=round5))
    damped = dict(cycling, **{'pitch.kp': 0.1, 'pitch.ki': 11.75, 'pitch.kd': 4.55,
                              'pitch.derivative_cutoff_hz': 50.0})
    values = np.array([[cycling[k] for k in names], [damped[k] for k in names]])
    paper = PRESETS['paper']
    zeta = linear.damping(round5, paper)['zeta']
    assert zeta < 0.0
    paid = tuning.damping_penalty(values, names, 0.0, paper, LEADLESS)
    assert paid[0] == pytest.approx(1.0 - 10.0 * zeta) and paid[1] == 0.0
    # more than any candidate that flies costs: a damped loop always wins
    assert paid[0] > 1.0
    # the lead-lag is part of the loop the penalty judges: the shipped lead damps round 5
    with_lead = tuning.damping_penalty(values, names, 0.0, paper, pid.default_gains())
    assert with_lead[0] == 0.0
    assert linear.damping(replace(round5, rotor_lead=0.3), paper)['zeta'] > 0.0


def test_trms_tune_min_damping_bounds_the_pid_it_finds(tmp_path, capsys):
    out = tmp_path / 't.json'
    assert tuning.main(['--controller', 'pid', '--generations', '1', '--duration', '0.5',
                        '--workers', '1', '--min-damping', '0.04', '--out', str(out)]) == 0
    record = json.loads(out.read_text())['pid']
    assert record['min_damping'] == 0.04
    assert record['pitch_damping']['zeta'] >= 0.04     # the shipped PID has 0.023
    with pytest.raises(SystemExit):
        tuning.main(['--controller', 'both', '--min-damping', '0.0'])
    assert 'needs --controller pid' in capsys.readouterr().err
    with pytest.raises(ValueError, match='PID only'):
        tuning.tune('afc', generations=1, min_damping=0.0)
    assert record['damped_axes'] == 'both'
    assert record['yaw_damping']['zeta'] >= 0.04


def test_the_damping_penalty_takes_the_least_damped_of_the_axes_asked_for():
    from trms_afc.physics.plant import PRESETS
    from trms_afc.simulation import linear
    names = tuning.keys('pid')
    # round 6 (docs/tuning_round6_damped.json): a damped pitch loop, a lightly damped yaw
    round6 = pid.PidGains(
        pitch=pid.PidAxisGains(kp=0.676, ki=23.9, kd=10.2, derivative_cutoff_hz=12.4),
        yaw=pid.PidAxisGains(kp=15.0, ki=62.7, kd=14.5, derivative_cutoff_hz=1.66))
    values = np.array([[tuning.gains_to_vector('pid', round6)[k] for k in names]])
    paper = PRESETS['paper']
    pitch = linear.damping(round6.pitch, paper)['zeta']
    yaw = linear.damping(round6.yaw, paper, axis='yaw')['zeta']
    assert yaw < 0.05 <= pitch
    assert tuning.damping_penalty(values, names, 0.05, paper, LEADLESS, axes='pitch')[0] == 0.0
    both = tuning.damping_penalty(values, names, 0.05, paper, LEADLESS, axes='both')[0]
    assert both == pytest.approx(1.0 + 10.0 * (0.05 - yaw))
    # held on drawn plants too, it pays for the least damped loop on any of them
    plants = tuning.damping_plants(paper, 5)
    assert len(plants) == 6 and plants[0] is paper
    worst = min(linear.damping(getattr(round6, a), q, axis=a)['zeta']
                for a in ('pitch', 'yaw') for q in plants)
    drawn = tuning.damping_penalty(values, names, 0.05, paper, LEADLESS, axes='both',
                                   draws=5)[0]
    assert worst < yaw and drawn == pytest.approx(1.0 + 10.0 * (0.05 - worst))


def test_trms_tune_can_start_from_the_gains_of_a_record(tmp_path):
    start = tmp_path / 'start.json'
    start.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': 3.0}, 'yaw': {'kd': 9.0}}}}))
    out = tmp_path / 't.json'
    assert tuning.main(['--controller', 'pid', '--generations', '1', '--duration', '0.5',
                        '--workers', '1', '--start-gains', str(start), '--out', str(out)]) == 0
    record = json.loads(out.read_text())['pid']
    assert record['start_gains']['pitch']['kp'] == 3.0
    assert record['start_gains']['yaw']['kd'] == 9.0
    assert record['start_gains']['pitch']['ki'] == pid.default_gains().pitch.ki
    begun = tuning.recorded_gains(start)['pid']
    short = [replace(sc, duration=0.5) for sc in tuning.tuning_scenarios()]
    # (a batch sums in another order than one run: the loop amplifies the last bits)
    assert record['start_cost'] == pytest.approx(tuning.objective('pid', begun, short),
                                                 rel=2e-3)
    start.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': -3.0}}}}))
    with pytest.raises(SystemExit):
        tuning.main(['--controller', 'pid', '--start-gains', str(start)])


def _plant_file(tmp_path):
    path = tmp_path / 'rig.yaml'
    plant_file.write(path, make_params('paper', {'T11': 0.7, 'Mg': 1.2, 'B1phi': 0.6}), 'paper')
    return str(path)


def test_trms_tune_tunes_on_a_plant_file(tmp_path):
    rig = _plant_file(tmp_path)
    gains = pid.default_gains()
    paper = tuning.objective('pid', gains, tuning.tuning_scenarios(1.0))
    on_rig = tuning.objective('pid', gains, tuning.on_plant(tuning.tuning_scenarios(1.0), rig))
    assert on_rig != paper
    out = tmp_path / 't.json'
    assert tuning.main(['--controller', 'pid', '--generations', '1', '--duration', '1.0',
                        '--workers', '1', '--out', str(out), '--plant', rig]) == 0
    record = json.loads(out.read_text())['pid']
    assert record['plant'] == rig and record['start_cost'] == pytest.approx(on_rig)
    with pytest.raises(SystemExit):
        tuning.main(['--plant', str(tmp_path / 'missing.yaml')])


def _scenarios_run(monkeypatch):
    """Let ``experiments.main`` run nothing; return the list the scenarios it would run go to."""
    seen = []
    monkeypatch.setattr(experiments, 'run_all',
                        lambda scenarios, **k: (seen.extend(scenarios), ([], []))[1])
    monkeypatch.setattr(experiments, 'write_outputs', lambda *a, **k: None)
    monkeypatch.setattr(experiments, 'markdown', lambda *a, **k: '')
    return seen


def test_trms_experiments_flies_every_scenario_on_a_plant_file(tmp_path, monkeypatch, capsys):
    rig = _plant_file(tmp_path)
    seen = _scenarios_run(monkeypatch)
    assert experiments.main(['--plant', rig, '--out', str(tmp_path / 'o')]) == 0
    assert seen and all(sc.plant_file == rig for sc in seen)
    seen.clear()
    assert experiments.main(['--plant', str(tmp_path / 'missing.yaml')]) == 2
    assert 'cannot read the plant file' in capsys.readouterr().err and not seen


def test_overload_scenarios_are_in_the_suite_and_end_when_the_wind_drops():
    suite = _suite_by_name()
    for name in ('overload_wind45', 'overload_wind75', 'overload_gust7'):
        assert name in suite
    wind45 = suite['overload_wind45']
    assert wind45.wind.mean_speed == 5.0 and wind45.wind.direction_deg == 45.0
    assert experiments.overload_end(wind45) == experiments.OVERLOAD_DROP
    gust = suite['overload_gust7']
    assert gust.wind.mean_speed + gust.wind.gusts[0].speed == pytest.approx(7.0)
    assert experiments.overload_end(gust) > gust.wind.gusts[0].time
    assert experiments.overload_end(suite['test4_step_wind']) is None


def test_a_wind_change_sets_the_mean_speed_from_its_time():
    from trms_afc.physics.wind import WindChange
    sc = Scenario(name='drop', duration=8.0, controllers=['afc'],
                  wind=WindParams(mean_speed=5.0, turbulence_intensity=0.0, ramp_time=0.0),
                  wind_enabled=True, wind_changes=[WindChange(4.0, 2.0)], seed=1)
    s = simulate(sc, 'afc').series
    assert np.allclose(s['wind_speed'][(s['t'] > 0.5) & (s['t'] < 3.9)], 5.0)
    assert np.allclose(s['wind_speed'][s['t'] > 4.01], 2.0)


def _series(t, err_pitch):
    return {'t': t, 'raw_pitch': err_pitch, 'pitch': np.zeros_like(t),
            'raw_yaw': np.zeros_like(t), 'yaw': np.zeros_like(t)}


def test_recovery_time_waits_for_the_error_to_stay_inside():
    t = np.arange(0.0, 20.0, 0.01)
    err = np.where(t < 13.0, 0.3, 0.01)
    err[(t > 11.0) & (t < 11.5)] = 0.0        # a passing crossing does not count
    assert experiments.recovery_time(_series(t, err), 10.0) == pytest.approx(3.0, abs=0.011)
    # A later excursion after the hold does not undo the recovery.
    err[(t > 16.0) & (t < 16.2)] = 0.2
    assert experiments.recovery_time(_series(t, err), 10.0) == pytest.approx(3.0, abs=0.011)
    assert experiments.recovery_time(_series(t, np.full_like(t, 0.3)), 10.0) == float('inf')


def test_first_return_is_the_first_sample_inside_without_a_hold():
    t = np.arange(0.0, 20.0, 0.01)
    err = np.where(t < 13.0, 0.3, 0.01)
    err[(t > 11.0) & (t < 11.5)] = 0.0
    first = experiments.recovery_time(_series(t, err), 10.0, hold=0.0)
    assert first == pytest.approx(1.0, abs=0.011)
    assert first < experiments.recovery_time(_series(t, err), 10.0)


def test_results_json_is_strict_json_with_never_as_null():
    doc = experiments.json_safe({'a': float('inf'), 'b': [1.0, float('nan')], 'c': 'x'})
    assert doc == {'a': None, 'b': [1.0, None], 'c': 'x'}
    json.dumps(doc, allow_nan=False)


def _step_rmse(out: Path, kind: str) -> float:
    doc = json.loads((out / 'results.json').read_text())
    return next(r['metrics']['rmse_raw'] for r in doc['runs']
                if r['controller'] == kind and not r['ideal_sensing'])


def test_scenario_and_prefilter_bandwidth_options_select_and_reshape(tmp_path):
    common = ['--scenario', 'test4_step_wind', '--duration', '4', '--monte-carlo', '0',
              '--workers', '1']
    assert experiments.main(common + ['--out', str(tmp_path / 'a')]) == 0
    assert experiments.main(common + ['--prefilter-bandwidth', '6', '--out',
                                      str(tmp_path / 'b')]) == 0
    doc = json.loads((tmp_path / 'a' / 'results.json').read_text())
    assert {r['scenario'] for r in doc['runs']} == {'test4_step_wind'}
    # A faster shaping brings the shaped step closer to the raw one: the PID's error moves.
    assert _step_rmse(tmp_path / 'a', 'pid') != _step_rmse(tmp_path / 'b', 'pid')


@pytest.mark.parametrize('argv, named', [
    (['--scenario', 'no_such_run'], 'no_such_run'),
    (['--prefilter-bandwidth', '0'], 'prefilter_bandwidth'),
])
def test_bad_scenario_or_bandwidth_is_refused_before_any_run(argv, named, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        experiments.main(argv + ['--out', str(tmp_path / 'o')])
    assert stop.value.code == 2
    assert named in capsys.readouterr().err
    assert not (tmp_path / 'o').exists()


def test_trms_experiments_flies_the_gains_of_a_tuning_record(tmp_path, monkeypatch, capsys):
    record = tmp_path / 'tuned.json'
    record.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': 3.5},
                                                    'yaw': {'ki': 50.0}}}}))
    seen = _scenarios_run(monkeypatch)
    assert experiments.main(['--gains', str(record), '--out', str(tmp_path / 'o')]) == 0
    shipped = pid.default_gains()
    assert seen and all(sc.pid_gains.pitch.kp == 3.5 and sc.pid_gains.yaw.ki == 50.0
                        and sc.pid_gains.pitch.ki == shipped.pitch.ki
                        and sc.afc_gains == closed_loop.afc.default_gains() for sc in seen)
    seen.clear()
    for bad, says in (({'pid': {'gains': {'pitch': {'kp': -1.0}}}}, 'kp'),
                      ({'pid': {'gains': {'pitch': {'kq': 1.0}}}}, 'kq'),
                      ({'pid': {'gains': {'roll': {'kp': 1.0}}}}, 'unknown axis roll'),
                      ({'lqr': {'gains': {}}}, "unknown controller 'lqr'"),
                      ([1, 2], 'not a trms_tune record')):
        record.write_text(json.dumps(bad))
        assert experiments.main(['--gains', str(record)]) == 2
        err = capsys.readouterr().err
        assert says in err and str(record) in err, err
    assert not seen


def test_trms_experiments_takes_one_record_per_controller(tmp_path, monkeypatch, capsys):
    pid_record = tmp_path / 'pid.json'
    pid_record.write_text(json.dumps({'pid': {'gains': {'pitch': {'windup_share': 1.0}}}}))
    afc_record = tmp_path / 'afc.json'
    afc_record.write_text(json.dumps({'afc': {'gains': {'yaw': {'lam': 2.0}}}}))
    seen = _scenarios_run(monkeypatch)
    assert experiments.main(['--gains', str(afc_record), '--gains', str(pid_record),
                             '--out', str(tmp_path / 'o')]) == 0
    assert seen and all(sc.pid_gains.pitch.windup_share == 1.0 and sc.afc_gains.yaw.lam == 2.0
                        for sc in seen)
    seen.clear()
    assert experiments.main(['--gains', str(pid_record), '--gains', str(pid_record)]) == 2
    assert 'pid gains given by two --gains records' in capsys.readouterr().err
    assert not seen


def test_trms_experiments_sets_single_gains_over_a_record(tmp_path, monkeypatch, capsys):
    record = tmp_path / 'pid.json'
    record.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': 3.5}}}}))
    seen = _scenarios_run(monkeypatch)
    assert experiments.main(['--gains', str(record), '--set', 'afc.yaw.gamma=10',
                             '--set', 'pid.yaw.ki=40', '--out', str(tmp_path / 'o')]) == 0
    shipped = closed_loop.afc.default_gains()
    assert seen and all(sc.afc_gains.yaw.gamma == 10.0 and sc.afc_gains.pitch == shipped.pitch
                        and sc.afc_gains.yaw.lam == shipped.yaw.lam
                        and sc.pid_gains.pitch.kp == 3.5 and sc.pid_gains.yaw.ki == 40.0
                        for sc in seen)
    seen.clear()
    for bad, says in (('afc.yaw.gamma', 'CONTROLLER.AXIS.GAIN=VALUE'),
                      ('afc.gamma=1', 'CONTROLLER.AXIS.GAIN=VALUE'),
                      ('afc.yaw.gamma=fast', "'afc.yaw.gamma=fast'"),
                      ('afc.yaw.gama=1', 'gama'),
                      ('afc.roll.gamma=1', 'unknown axis roll'),
                      ('lqr.yaw.q=1', "unknown controller 'lqr'"),
                      ('afc.yaw.gamma=-1', 'gamma'),
                      ('pid.pitch.kp=nan', 'kp')):
        assert experiments.main(['--set', bad]) == 2, bad
        assert says in capsys.readouterr().err, bad
    assert not seen


_HELD_OUT = tuning.validation_scenarios


def _short_checks(duration=1.0):
    return [replace(sc, duration=duration) for sc in _HELD_OUT()]


def test_held_out_figures_over_seeds_are_the_spread_of_single_runs():
    gains = pid.default_gains()
    sc = _short_checks(2.0)[:1]
    checks = tuning.validate('pid', gains, sc, seeds=(301, 302, 303))
    alone = [simulate(replace(sc[0], seed=s, pid_gains=gains), 'pid').metrics['rmse_raw']
             for s in (301, 302, 303)]
    spread = checks[0]['over_seeds']
    assert spread['seeds'] == 3
    assert spread['mean'] == pytest.approx(np.mean(alone), rel=1e-6)
    assert spread['sd'] == pytest.approx(np.std(alone), rel=1e-3, abs=1e-9)
    assert spread['max'] == pytest.approx(max(alone), rel=1e-6)
    assert tuning.held_out_score(checks) == spread['mean']
    assert not set(tuning.VALIDATION_SEEDS) & {sc.seed for sc in tuning.tuning_scenarios(
        with_gust=True) + tuning.validation_scenarios()}


def test_trms_tune_validate_ranks_the_shipped_and_recorded_gains(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tuning, 'validation_scenarios', _short_checks)
    record = tmp_path / 'r.json'
    record.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': 0.5}}}}))
    assert tuning.main(['--validate', str(record)]) == 0
    out = capsys.readouterr().out
    table = [line for line in out.splitlines() if line.startswith('| PID') or
             line.startswith('| AFC')]
    assert len(table) == 3     # shipped AFC and PID, the record's PID
    assert any(str(record) in line for line in table)
    from trms_afc.physics.plant import PRESETS
    from trms_afc.simulation import linear
    kp_half = replace(pid.default_gains().pitch, kp=0.5)
    zeta = linear.damping(kp_half, PRESETS['paper'])['zeta']
    line = next(line for line in table if str(record) in line)
    assert f'{zeta:.3f} at' in line                   # how damped its pitch loop is
    assert next(line for line in table if line.startswith('| AFC')).endswith('| - | - | - |')
    yaw = linear.damping(pid.default_gains().yaw, PRESETS['paper'], axis='yaw')['zeta']
    assert f'| {yaw:.3f} at' in line and ' of 100) |' in line
    record.write_text('{}')
    assert tuning.main(['--validate', str(record)]) == 0   # an empty record adds nothing
    record.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': -1.0}}}}))
    with pytest.raises(SystemExit):
        tuning.main(['--validate', str(record)])
