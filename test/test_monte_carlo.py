"""Check the Monte Carlo draws, its summary and the ``--monte-carlo`` path of trms_experiments."""

import json
import math

import numpy as np
import pytest

from trms_afc.control.reference import ReferenceSpec
from trms_afc.physics.plant import UNCERTAIN
from trms_afc.physics.wind import WindParams
from trms_afc.simulation import experiments
from trms_afc.simulation import monte_carlo
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate
from trms_afc.simulation.scenario import from_dict
from trms_afc.simulation.scenario import ScenarioError


def test_draws_are_reproducible_within_the_spread_and_their_own_stream():
    a = monte_carlo.draw_variants(50, 0.2, seed=21)
    b = monte_carlo.draw_variants(50, 0.2, seed=21)
    assert a == b
    assert len(set(a.seeds)) == 50
    factors = np.array([[s[k] for k in UNCERTAIN] for s in a.scales])
    assert factors.shape == (50, len(UNCERTAIN))
    assert np.all((factors >= 0.8) & (factors <= 1.2))
    assert factors.min() < 0.85 and factors.max() > 1.15      # the whole box is used
    assert monte_carlo.draw_variants(50, 0.2, seed=22).seeds != a.seeds
    # Not the tuning scenarios' seeds.
    assert not {101, 102, 103, 104} & set(a.seeds)
    with pytest.raises(ValueError, match='variant'):
        monte_carlo.draw_variants(0)
    with pytest.raises(ValueError, match='spread'):
        monte_carlo.draw_variants(3, 1.5)


def _short():
    return Scenario(name='mc', duration=3.0,
                    reference_pitch=ReferenceSpec('step', 0.2, 30.0, 0.0, 0.5),
                    reference_yaw=ReferenceSpec('sine', 0.3, 10.0, 0.0, 0.0),
                    wind=WindParams(mean_speed=3.8), wind_enabled=True, seed=5)


def test_a_lane_of_the_monte_carlo_is_that_variant_run_alone():
    from dataclasses import replace
    sc = replace(_short(), plant_scale={'Mg': 1.1}, monte_carlo_variants=3)
    variants = monte_carlo.draw_variants(3, 0.2, sc.seed)
    batch = monte_carlo.run_batch(sc, 'afc', variants)
    one = monte_carlo.variant_scenario(sc, variants, 1)
    # The variant's factors multiply the scenario's own scaling.
    assert one.plant_scale['Mg'] == pytest.approx(1.1 * variants.scales[1]['Mg'])
    assert one.seed == variants.seeds[1] and one.monte_carlo_variants == 0
    alone = simulate(one, 'afc')
    assert batch.metrics['rmse_raw'][1] == pytest.approx(alone.metrics['rmse_raw'], rel=1e-9)


def test_summary_compares_the_same_variants():
    sc = _short()
    variants = monte_carlo.draw_variants(4, 0.2, sc.seed)
    results = {kind: monte_carlo.run_batch(sc, kind, variants) for kind in ('afc', 'pid')}
    entry = monte_carlo.summarise(sc, variants, 0.2, results)
    afc = results['afc'].metrics['rmse_raw']
    pid = results['pid'].metrics['rmse_raw']
    ratio = afc / pid
    assert entry['variants'] == 4 and entry['spread'] == 0.2
    assert entry['ratio']['median'] == pytest.approx(float(np.median(ratio)))
    assert entry['ratio']['max'] == pytest.approx(float(np.max(ratio)))
    assert entry['afc_better_fraction'] == pytest.approx(float(np.mean(afc < pid)))
    exact = results['afc'].metrics['rmse_shaping'] / pid
    assert entry['ratio_if_exact']['median'] == pytest.approx(float(np.median(exact)))
    # The shaping does not see the plant: one floor for every variant and both controllers.
    np.testing.assert_array_equal(results['afc'].metrics['rmse_shaping'],
                                  results['pid'].metrics['rmse_shaping'])
    assert np.ptp(results['afc'].metrics['rmse_shaping']) == 0.0
    worst = int(np.argmax(ratio))
    assert entry['worst']['seed'] == variants.seeds[worst]
    assert entry['worst']['afc'] == pytest.approx(float(afc[worst]))
    assert entry['afc']['diverged'] == 0 and entry['afc']['max_abs_u'] <= sc.u_limit
    assert set(entry) >= {'scenario', 'variants', 'spread', 'afc', 'pid', 'ratio',
                          'afc_better_fraction', 'worst'}


def test_recovery_spread_keeps_never_as_inf_and_counts_the_goal():
    stats = monte_carlo.recovery_stats(np.array([1.0, 4.0, 6.0, np.inf, np.nan]),
                                       np.array([0.0, 1.0, 3.0, 4.0, 5.0]))
    assert stats['median'] == 6.0
    assert stats['p95'] == float('inf')
    assert stats['within_goal'] == pytest.approx(2 / 5)
    assert stats['never'] == 2      # NaN counts as never, not as a hole
    assert stats['at_limit_median_back'] == pytest.approx(0.5)   # of 1.0 s and 4.0 s
    assert stats['at_limit_median_late'] == pytest.approx(4.0)   # of 6.0 s, inf and NaN
    every = monte_carlo.recovery_stats(np.array([1.0, 2.0]), np.array([0.0, 0.5]))
    assert math.isnan(every['at_limit_median_late'])             # no late variant


def test_an_overload_monte_carlo_reports_each_controllers_recovery():
    from trms_afc.physics.wind import Gust
    sc = Scenario(name='gusty', duration=6.0,
                  reference_pitch=ReferenceSpec('step', 0.1, 30.0, 0.0, 0.2),
                  reference_yaw=ReferenceSpec('step', 0.2, 30.0, 0.0, 0.2),
                  wind=WindParams(mean_speed=3.8, gusts=[Gust(2.0, 2.0, 2.0)]),
                  wind_enabled=True, seed=5)
    variants = monte_carlo.draw_variants(3, 0.2, sc.seed)
    end = experiments.overload_end(sc)
    results = {kind: monte_carlo.run_batch(sc, kind, variants, end) for kind in ('afc', 'pid')}
    entry = monte_carlo.summarise(sc, variants, 0.2, results)
    for kind in ('afc', 'pid'):
        m = results[kind].metrics
        assert entry[kind]['recovery'] == monte_carlo.recovery_stats(m['recovery_s'],
                                                                     m['at_limit_s'])
    assert 'Recovery after the overload' in monte_carlo.markdown([entry])
    plain = monte_carlo.summarise(sc, variants, 0.2, {
        kind: monte_carlo.run_batch(sc, kind, variants) for kind in ('afc', 'pid')})
    assert 'recovery' not in plain['afc']
    assert 'Recovery' not in monte_carlo.markdown([plain])


def test_diverged_flags_non_finite_runaway_and_over_voltage_lanes():
    m = {'finite': np.array([True, False, True, True]),
         'max_error_raw': np.array([0.1, 0.1, 5.0, 0.1]),
         'max_abs_u': np.array([2.5, 1.0, 1.0, 2.6])}
    assert monte_carlo.diverged(m, 2.5).tolist() == [False, True, True, True]


def test_command_runs_a_monte_carlo_and_writes_its_entry_and_plot(tmp_path):
    scen = tmp_path / 'mc.yaml'
    scen.write_text('name: mc\nduration: 2.0\nwind: {enabled: true}\n'
                    'monte_carlo: {variants: 3, spread: 0.1}\n'
                    'reference: {pitch: {kind: step, amplitude: 0.1}}\n')
    out = tmp_path / 'out'
    assert experiments.main([str(scen), '--out', str(out), '--workers', '1']) == 0
    doc = json.loads((out / 'results.json').read_text())
    (entry,) = doc['monte_carlo']
    assert entry['scenario'] == 'mc' and entry['variants'] == 3 and entry['spread'] == 0.1
    assert (out / 'monte_carlo_mc.png').stat().st_size > 1000
    assert 'Monte Carlo' in (out / 'results.md').read_text()
    # --monte-carlo overrides the file; 0 switches it off.
    out2 = tmp_path / 'out2'
    assert experiments.main([str(scen), '--out', str(out2), '--workers', '1',
                             '--monte-carlo', '0']) == 0
    assert json.loads((out2 / 'results.json').read_text())['monte_carlo'] == []


def test_scenario_key_is_validated_before_anything_runs():
    sc = from_dict({'name': 'x', 'monte_carlo': {'variants': 7, 'spread': 0.3}})
    assert (sc.monte_carlo_variants, sc.monte_carlo_spread) == (7, 0.3)
    with pytest.raises(ScenarioError, match='monte_carlo.spread'):
        from_dict({'name': 'x', 'monte_carlo': {'spread': 2.0}})
    with pytest.raises(ScenarioError, match='monte_carlo.variant'):
        from_dict({'name': 'x', 'monte_carlo': {'variant': 3}})
    sc = from_dict({'name': 'x', 'wind': {'changes': [{'time': 3.0, 'mean_speed': 2.0}]}})
    assert sc.wind_changes[0].mean_speed == 2.0
    with pytest.raises(ScenarioError, match='mean_speed'):
        from_dict({'name': 'x', 'wind': {'changes': [{'time': 3.0, 'mean_speed': 20.0}]}})


def test_the_paper_suite_runs_table3_and_overload_as_monte_carlo():
    suite = {sc.name: sc for sc in experiments.paper_suite()}
    for name in list(experiments.PAPER_TABLE3) + ['overload_wind45', 'overload_gust7']:
        assert suite[name].monte_carlo_variants == experiments.MONTE_CARLO_VARIANTS == 100
    assert suite['test1_sine_slow'].monte_carlo_variants == 0
