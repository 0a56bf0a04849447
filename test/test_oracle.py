"""The best clairvoyant input over a window (simulation.oracle)."""

from dataclasses import replace

import numpy as np
import pytest

from trms_afc.simulation import experiments
from trms_afc.simulation import oracle


def _step(duration=4.0):
    sc = next(s for s in experiments.paper_suite(duration) if s.name == 'test4_step_wind')
    return replace(sc, monte_carlo_variants=0)


@pytest.fixture(scope='module')
def step_runs():
    sc = _step()
    return sc, {kind: oracle.replay(sc, kind) for kind in sc.controllers}


def test_replay_gives_the_run_s_own_angles(step_runs):
    sc, runs = step_runs
    for rep in runs.values():
        at_ticks = rep.states[:, ::rep.every]
        assert np.array_equal(at_ticks[0], rep.series['pitch'])
        assert np.array_equal(at_ticks[2], rep.series['yaw'])
        assert np.any(rep.torques != 0.0)     # the wind is in it


def test_gradient_is_that_of_the_cost(step_runs):
    sc, runs = step_runs
    problem = oracle._Problem(sc, runs['afc'], oracle.Window(1.0, 1.6, 0.2))
    v = problem.guess(runs['afc'].voltages)
    v[0] = sc.u_limit                     # a main voltage at its limit, the delicate case
    cost, grad = problem.cost_and_gradient(v)
    h = 1e-4
    for i in range(v.size):
        # Inside the limits, at the upper one from below (the motor saturates above it).
        up, down = v.copy(), v.copy()
        up[i] = min(v[i] + h, sc.u_limit)
        down[i] -= h
        secant = ((problem.cost_and_gradient(up)[0] - problem.cost_and_gradient(down)[0])
                  / (up[i] - down[i]))
        assert grad[i] == pytest.approx(secant, rel=2e-3, abs=1e-6)
    assert cost == pytest.approx(float(problem.errors(problem.trajectory(v)).sum()))


@pytest.fixture(scope='module')
def best_step(step_runs):
    sc, runs = step_runs
    return oracle.best_inputs(sc, oracle.Window(1.0, 3.0, 0.25), 'afc', guesses=runs)


def test_best_input_beats_both_controllers_within_the_limit(step_runs, best_step):
    sc, runs = step_runs
    best = best_step
    assert best.ticks == 1000
    assert np.all(np.abs(best.voltages) <= sc.u_limit)
    assert sum(best.sumsq) < 0.95 * sum(best.controller_sumsq)
    assert sum(best.sumsq) <= min(cost for _, cost in best.starts) + 1e-12
    assert [name for name, _ in best.starts] == ['afc', 'pid']
    assert best.rmse_floor() < best.rmse_if_best() < np.sqrt(best.run_sumsq / best.run_ticks)
    # The best input's own trajectory gives the sums it reports.
    err = [(best.series['raw_' + axis] - best.series[axis]) ** 2 for axis in ('pitch', 'yaw')]
    assert (float(err[0].sum()), float(err[1].sum())) == pytest.approx(best.sumsq)
    s = runs['afc'].series
    window = (s['t'] > 1.0 + 1e-9) & (s['t'] <= 3.0 + 1e-9)
    shaping = [float(np.sum((s['raw_' + a][window] - s['ref_' + a][window]) ** 2))
               for a in ('pitch', 'yaw')]
    assert best.shaping_sumsq == pytest.approx(shaping)
    assert best.shaping_sumsq[1] > 0.0


def test_the_report_gives_the_budget_outside_the_window(best_step):
    floor = best_step.rmse_floor()
    # A goal below what the window alone scores leaves nothing; one above it leaves room.
    tight = oracle.report(best_step, {'pid': floor / 0.7 * 0.99}, None)
    assert 'none: the best window alone is above it' in tight
    loose = oracle.report(best_step, {'pid': floor / 0.7 * 1.5}, 2.0)
    budget = best_step.budget_outside(floor * 1.5)
    assert budget > 0.0 and f'at most {budget:.1f} rad^2' in loose
    assert 'after the end of the overload at 2 s: best input' in loose


@pytest.mark.parametrize('window, words', [
    (oracle.Window(3.0, 2.0), 'start < end'),
    (oracle.Window(1.0, 5.0), 'start < end <= 4'),
    (oracle.Window(1.0, 2.0, 0.003), 'whole number of control periods'),
    (oracle.Window(1.0, 1.05, 0.1), 'shorter than one segment'),
])
def test_a_bad_window_is_refused_by_name(window, words):
    with pytest.raises(ValueError, match=words):
        window.validate(_step())


def test_the_command_refuses_a_bad_window(capsys):
    with pytest.raises(SystemExit) as stop:
        oracle.main(['--scenario', 'test4_step_wind', '--window', '5', '70'])
    assert stop.value.code == 2
    assert 'start < end <= 60' in capsys.readouterr().err


def test_variants_are_those_of_the_monte_carlo():
    from trms_afc.simulation import monte_carlo
    sc = replace(_step(), monte_carlo_variants=5)
    lines = []
    out = oracle.variants_report(sc, oracle.Window(1.0, 2.0, 0.25), 2, 50, workers=1,
                                 log=lines.append)
    assert len(out) == 2 and len(lines) == 4
    batch = monte_carlo.run_batch(sc, 'pid', monte_carlo.draw_variants(5, 0.2, sc.seed))
    for i, (best, rmse) in enumerate(out):
        assert rmse['pid'] == pytest.approx(batch.metrics['rmse_raw'][i], rel=1e-9)
        assert best.starts[0][0] == 'afc' and len(best.starts) == 1
        assert best.rmse_floor() < best.rmse_if_best()
    assert lines[-1].startswith('  over the 2: afc/pid median')
    assert 'after the window, mean pitch error / main motor at its limit: afc ' in lines[1]


def test_pitch_after_is_the_sag_and_the_time_at_the_limit_past_a_time():
    t = np.arange(10) * 0.5
    series = {'t': t, 'raw_pitch': np.full(10, 0.2),
              'pitch': np.where(t > 2.0, 0.1, 0.3),
              'u_main': np.array([0, 0, 0, 0, 0, 2.5, -2.5, 1.0, 2.5, 2.4])}
    rep = oracle.Replay('afc', np.zeros((7, 1)), np.zeros((2, 0)), np.zeros((2, 0)), series,
                        2)
    mean, share = oracle.pitch_after(rep, 2.0, 2.5)
    assert mean == pytest.approx(0.1)
    assert share == pytest.approx(3 / 5)


def test_variants_of_an_overload_say_when_each_is_back():
    from trms_afc.physics.wind import Gust
    gust = next(s for s in experiments.overload_scenarios(6.0) if s.name == 'overload_gust7')
    sc = replace(gust, wind=replace(gust.wind, gusts=[Gust(1.0, 3.2, 1.9)]),
                 monte_carlo_variants=3)
    end = experiments.overload_end(sc)
    assert end == pytest.approx(2.0)
    lines = []
    oracle.variants_report(sc, oracle.Window(2.0, 5.5, 0.5), 1, 20, workers=1,
                           log=lines.append)
    assert '; back in: afc ' in lines[1] and ' s, best input ' in lines[1]
    assert lines[-1].startswith('  back within 5 s: afc in ') and lines[-1].endswith('of the 1')
