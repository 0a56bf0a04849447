"""Check the closed loop: reproducibility, metrics, disturbances and finiteness of short runs."""

from dataclasses import replace
import math

import numpy as np
import pytest

from trms_afc.base.fields import spec
from trms_afc.control.reference import ReferenceSpec
from trms_afc.simulation.closed_loop import accumulate
from trms_afc.simulation.closed_loop import at_limit
from trms_afc.simulation.closed_loop import finish
from trms_afc.simulation.closed_loop import fold_recovery
from trms_afc.simulation.closed_loop import metrics
from trms_afc.simulation.closed_loop import RecoveryWatch
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import SERIES
from trms_afc.simulation.closed_loop import simulate
from trms_afc.simulation.closed_loop import simulate_batch
from trms_afc.physics.wind import Jerk


def _scenario(**kw):
    base = dict(name='unit', duration=5.0, wind_enabled=True, seed=3,
                reference_pitch=ReferenceSpec('step', 0.2),
                reference_yaw=ReferenceSpec('step', 0.3))
    base.update(kw)
    return Scenario(**base)


def test_same_seed_gives_identical_series():
    a = simulate(_scenario(), 'afc')
    b = simulate(_scenario(), 'afc')
    assert set(a.series) == set(SERIES)
    for name in SERIES:
        np.testing.assert_array_equal(a.series[name], b.series[name])
    assert a.metrics == b.metrics


def test_different_seed_differs_under_wind():
    a = simulate(_scenario(duration=3.0), 'pid')
    b = simulate(_scenario(duration=3.0, seed=4), 'pid')
    assert not np.array_equal(a.series['wind_speed'], b.series['wind_speed'])
    assert not np.array_equal(a.series['pitch'], b.series['pitch'])


def _series(n, **columns):
    out = {name: np.zeros(n) for name in SERIES}
    out['s_pitch'] = np.full(n, math.nan)      # a PID run has no sliding variable
    out['s_yaw'] = np.full(n, math.nan)
    out.update(columns)
    return out


def test_metrics_on_hand_made_series():
    series = _series(
        4,
        ref_pitch=np.array([3.0, 0.0, 1.0, 0.0]),
        pitch=np.array([0.0, 0.0, 1.0, 1.0]),
        ref_yaw=np.array([4.0, 0.0, 0.0, 0.0]),
        u_main=np.array([2.5, -2.5, 1.0, 0.0]),
        u_tail=np.array([0.0, 2.0, 0.0, 2.5]),
    )
    m = metrics(series, 0.5, 2.5)
    # e_pitch = (3, 0, 0, -1), e_yaw = (4, 0, 0, 0): Euclidean (5, 0, 0, 1).
    assert m['rmse_pitch'] == pytest.approx(math.sqrt(10.0 / 4.0))
    assert m['rmse_yaw'] == pytest.approx(math.sqrt(16.0 / 4.0))
    assert m['rmse'] == pytest.approx(math.sqrt(26.0 / 4.0))
    assert m['max_error_pitch'] == pytest.approx(3.0)
    assert m['max_error'] == pytest.approx(5.0)
    # Energy: sum of u1^2 + u2^2 times dt = (6.25 + 10.25 + 1 + 6.25) * 0.5.
    assert m['energy'] == pytest.approx(23.75 * 0.5)
    assert m['saturation_main'] == pytest.approx(0.5)
    assert m['saturation_tail'] == pytest.approx(0.25)
    assert m['max_abs_u'] == pytest.approx(2.5)
    assert m['finite'] is True


def test_mean_error_and_command_spread_per_axis():
    series = _series(
        4,
        raw_pitch=np.array([0.3, 0.1, 0.1, 0.3]),
        pitch=np.array([0.0, 0.0, 0.2, 0.2]),
        raw_yaw=np.zeros(4),
        yaw=np.array([0.1, 0.1, 0.1, 0.1]),
        u_main=np.array([0.0, 1.0, 0.0, 1.0]),
        u_tail=np.array([2.0, 2.0, 2.5, 2.5]),
    )
    m = metrics(series, 0.5, 2.5)
    # Raw errors: pitch (0.3, 0.1, -0.1, 0.1), yaw -0.1 throughout: offsets, signed.
    assert m['mean_error_raw_pitch'] == pytest.approx(0.1)
    assert m['mean_error_raw_yaw'] == pytest.approx(-0.1)
    # Main (0, 1, 0, 1): mean 0.5, spread 0.5; tail (2, 2, 2.5, 2.5): mean 2.25, spread 0.25.
    assert m['command_sd_main'] == pytest.approx(0.5)
    assert m['command_sd_tail'] == pytest.approx(0.25)
    # Folded in stretches (as a batch logs them), the same figures.
    sums = None
    for part in (slice(0, 1), slice(1, 3), slice(3, 4)):
        sums = accumulate(sums, {k: v[part] for k, v in series.items()}, 2.5)
    chunked = finish(sums, 0.5)
    for key in ('mean_error_raw_pitch', 'mean_error_raw_yaw', 'command_sd_main',
                'command_sd_tail'):
        assert chunked[key] == pytest.approx(m[key]), key


def test_shaping_metrics_are_the_shaped_reference_against_the_raw_one():
    series = _series(
        4,
        raw_pitch=np.array([1.0, 1.0, 1.0, 1.0]),
        ref_pitch=np.array([0.0, 0.5, 1.0, 1.0]),
        raw_yaw=np.array([2.0, 2.0, 0.0, 0.0]),
        pitch=np.array([5.0, 5.0, 5.0, 5.0]),     # the controller's error plays no part
    )
    m = metrics(series, 0.5, 2.5)
    assert m['rmse_shaping_pitch'] == pytest.approx(math.sqrt(1.25 / 4.0))
    assert m['rmse_shaping_yaw'] == pytest.approx(math.sqrt(8.0 / 4.0))
    assert m['rmse_shaping'] == pytest.approx(math.sqrt(9.25 / 4.0))


def test_the_lag_of_a_shaped_step_is_that_of_the_filter():
    # w^3/(s + w)^3 on a step A: the error (1 + wt + (wt)^2/2) e^(-wt) A integrates in
    # square to 33/16 A^2 / w; the yaw reference is constant, so it adds nothing.
    amplitude, w, duration = 0.3, 2.5, 20.0
    sc = _scenario(duration=duration, wind_enabled=False, prefilter_bandwidth=w,
                   reference_pitch=ReferenceSpec('step', amplitude, start=1.0),
                   reference_yaw=ReferenceSpec('constant'))
    m = simulate(sc, 'pid').metrics
    expected = math.sqrt(33.0 / 16.0 * amplitude ** 2 / w / duration)
    assert m['rmse_shaping_pitch'] == pytest.approx(expected, rel=0.01)
    assert m['rmse_shaping_yaw'] == 0.0
    assert m['rmse_shaping'] == pytest.approx(m['rmse_shaping_pitch'])


def test_metrics_flag_non_finite_states():
    assert metrics(_series(3), 0.1, 2.5)['finite'] is True
    series = _series(3, pitch=np.array([0.0, math.nan, 0.0]))
    assert metrics(series, 0.1, 2.5)['finite'] is False
    series = _series(3, u_tail=np.array([0.0, math.inf, 0.0]))
    assert metrics(series, 0.1, 2.5)['finite'] is False


@pytest.mark.parametrize('kind', ('afc', 'pid'))
def test_short_closed_loop_is_finite_and_within_limits(kind):
    sc = _scenario(duration=6.0, jerks=[Jerk(time=3.0)])
    result = simulate(sc, kind)
    s = result.series
    assert result.controller == kind
    assert result.scenario == 'unit'
    n = int(round(sc.duration / sc.control_period)) + 1
    assert all(len(v) == n for v in s.values())
    np.testing.assert_allclose(s['t'], np.arange(n) * sc.control_period, atol=1e-9)
    for name in ('pitch', 'yaw', 'pitch_meas', 'yaw_meas', 'u_main', 'u_tail', 'ref_pitch',
                 'ref_yaw', 'w_pitch', 'w_yaw', 'wind_speed'):
        assert np.all(np.isfinite(s[name])), name
    assert np.max(np.abs(s['u_main'])) <= sc.u_limit
    assert np.max(np.abs(s['u_tail'])) <= sc.u_limit
    assert result.metrics['finite'] is True
    assert result.metrics['max_abs_u'] <= sc.u_limit
    # The controller moved the beam toward the reference.
    assert np.max(s['pitch']) > 0.05
    if kind == 'afc':
        assert np.all(np.isfinite(s['s_pitch']))


def test_disturbances_only_when_scheduled():
    sc = _scenario(duration=3.0, wind_enabled=False,
                   jerks=[Jerk(time=1.0, pitch_torque=0.1, yaw_torque=0.05, duration=0.2)])
    s = simulate(sc, 'pid').series
    t = s['t']
    outside = (t < 1.0) | (t > 1.21)
    assert np.all(s['w_pitch'][outside] == 0.0)
    assert np.all(s['w_yaw'][outside] == 0.0)
    assert np.all(s['wind_speed'] == 0.0)
    assert np.max(s['w_pitch']) == pytest.approx(0.1, rel=0.01)
    assert np.max(s['w_yaw']) == pytest.approx(0.05, rel=0.01)


def test_wind_switches_on_at_on_time():
    sc = _scenario(duration=3.0, wind_on_time=1.0)
    s = simulate(sc, 'pid').series
    t = s['t']
    assert np.all(s['wind_speed'][t <= 1.0] == 0.0)
    assert np.all(s['wind_speed'][t > 1.1] > 0.0)


def test_ideal_sensing_override():
    sc = _scenario(duration=1.0)
    ideal = simulate(sc, 'pid', ideal_sensing=True)
    assert ideal.ideal_sensing is True
    np.testing.assert_array_equal(ideal.series['pitch_meas'], ideal.series['pitch'])
    real = simulate(sc, 'pid', ideal_sensing=False)
    assert real.ideal_sensing is False
    assert not np.array_equal(real.series['pitch_meas'], real.series['pitch'])
    assert np.max(np.abs(real.series['pitch_meas'] - real.series['pitch'])) < 0.01
    assert sc.sensing.ideal is False                   # the scenario itself is untouched


def test_progress_callback_reaches_the_end():
    seen = []
    simulate(_scenario(duration=1.0), 'pid', progress=seen.append)
    assert seen
    assert seen == sorted(seen)
    assert 0.0 <= seen[0] and seen[-1] <= 1.0
    assert seen[-1] > 0.9


def test_batch_lanes_equal_single_runs(monkeypatch):
    from dataclasses import replace
    from trms_afc.simulation import closed_loop
    monkeypatch.setattr(closed_loop, 'BATCH_CHUNK', 97)    # several chunks, a partial last one
    sc = _scenario(duration=1.5, plant_scale={'I2': 1.1}, jerks=[Jerk(time=0.5)])
    seeds = [3, 8, 8]
    scales = [{}, {'I1': 1.1}, {'I1': 0.9, 'k2': 1.05}]
    for kind in ('afc', 'pid'):
        batch = closed_loop.simulate_batch(sc, kind, seeds, scales, record=True)
        assert batch.series['pitch'].shape == (751, 3)
        for i, (seed, scale) in enumerate(zip(seeds, scales)):
            merged = dict(scale, I2=1.1 * scale.get('I2', 1.0))
            one = simulate(replace(sc, seed=seed, plant_scale=merged), kind)
            for name in ('pitch', 'yaw', 'u_main', 'u_tail', 'wind_speed', 's_pitch'):
                np.testing.assert_allclose(batch.series[name][:, i], one.series[name],
                                           rtol=1e-9, atol=1e-12, err_msg=name)
            for name, value in one.metrics.items():
                if name == 'finite':
                    assert bool(batch.metrics[name][i]) is value
                else:
                    assert batch.metrics[name][i] == pytest.approx(value, rel=1e-9, abs=1e-15), \
                        name


def test_batch_without_record_gives_metrics_only():
    from trms_afc.simulation.closed_loop import simulate_batch
    res = simulate_batch(_scenario(duration=0.5), 'pid', [1, 2])
    assert res.series is None
    assert res.metrics['rmse'].shape == (2,)
    assert res.seeds == [1, 2] and res.plant_scales == [{}, {}]
    with pytest.raises(ValueError, match='at least one seed'):
        simulate_batch(_scenario(duration=0.5), 'pid', [])
    with pytest.raises(ValueError, match='plant_scales'):
        simulate_batch(_scenario(duration=0.5), 'pid', [1, 2], [{}])


@pytest.mark.parametrize('kind', ('afc', 'pid'))
def test_a_batch_with_one_gain_set_per_lane_equals_single_runs(kind):
    from trms_afc.control import afc
    from trms_afc.control import pid
    from trms_afc.physics.wind import WindParams
    base = {'afc': afc.default_gains, 'pid': pid.default_gains}[kind]()
    factors = np.array([0.7, 1.0, 1.4])
    axes = {}

    def scaled(name, value, factor):
        # Held at the gain's declared maximum (windup_share: 1, the whole command).
        hi = spec(type(base.pitch), name).hi
        return value * factor if hi is None else np.minimum(value * factor, hi)

    for axis in ('pitch', 'yaw'):
        g = getattr(base, axis)
        axes[axis] = replace(g, **{name: np.array(scaled(name, getattr(g, name), factors))
                                   for name in g.__dict__})
    lane_gains = type(base)(**axes)
    sc = Scenario(name='lanes', duration=2.0, controllers=[kind],
                  reference_pitch=ReferenceSpec('step', 0.2, 30.0, 0.0, 0.2),
                  reference_yaw=ReferenceSpec('sine', 0.3, 8.0, 0.0, 0.0),
                  wind=WindParams(mean_speed=3.0), wind_enabled=True, seed=4)
    batch = simulate_batch(replace(sc, **{f'{kind}_gains': lane_gains}), kind, [4, 4, 4])
    for i, f in enumerate(factors):
        one = type(base)(**{axis: replace(getattr(base, axis), **{
            name: float(scaled(name, getattr(getattr(base, axis), name), f))
            for name in getattr(base, axis).__dict__}) for axis in ('pitch', 'yaw')})
        alone = simulate(replace(sc, **{f'{kind}_gains': one}), kind)
        expected = alone.metrics['rmse_raw']
        assert batch.metrics['rmse_raw'][i] == pytest.approx(expected, rel=1e-9)


def test_a_non_finite_command_marks_the_run_not_finite():
    from trms_afc.control import afc
    sc = Scenario(name='nan', duration=0.5, controllers=['afc'], seed=1)
    good = simulate(sc, 'afc').metrics
    assert good['finite']

    def broken(kind, gains, u_limit, lanes=None):
        # A NaN in Theta makes every pitch command NaN before its saturation.
        ctrl = afc.AfcTwoAxisController(gains, u_limit, lanes)
        ctrl.axes[0].theta[:] = float('nan')
        return ctrl
    import trms_afc.simulation.closed_loop as cl
    original = cl.make_controller
    cl.make_controller = broken
    try:
        bad = simulate(sc, 'afc')
    finally:
        cl.make_controller = original
    assert not bad.metrics['finite']
    assert np.all(bad.series['u_main'] == 0.0)   # what reached the motor: 0 V


def _back_by_definition(t, inside, since, window):
    """Return when from ``since`` a first ``window`` samples are all inside, or inf."""
    for k in range(t.size - window + 1):
        if t[k] >= since and inside[k:k + window].all():
            return t[k] - since
    return math.inf


def test_recovery_folded_in_stretches_is_the_definition_on_the_whole_run():
    rng = np.random.default_rng(7)
    t = np.arange(400) * 0.01
    # Lanes with runs of all lengths, one never inside, one inside from the start.
    inside = rng.random((400, 6)) < np.array([0.9, 0.97, 0.99, 0.5, 0.0, 1.0])
    watch = RecoveryWatch.after(1.0, 0.01, hold=0.2)
    assert watch.window == 20
    for cuts in ([], [57, 101, 102, 350], list(range(3, 400, 13))):
        state = None
        for part in np.split(np.arange(400), cuts):
            state = fold_recovery(state, t[part], inside[part], watch)
        for lane in range(6):
            assert state['back'][lane] == pytest.approx(
                _back_by_definition(t, inside[:, lane], 1.0, 20)), (cuts, lane)
            assert state['first'][lane] == pytest.approx(
                _back_by_definition(t, inside[:, lane], 1.0, 1)), (cuts, lane)
    assert math.isinf(state['back'][4]) and state['back'][5] == pytest.approx(0.0)


def test_at_limit_is_a_motor_at_its_limit_pushing_toward_a_reference_it_is_away_from():
    zeros = np.zeros(7)
    series = {
        # pitch 0.1 under its reference, the main motor: at +2.5 (pushing up: counts), at
        # -2.5 (braking), at 2.4 (not at the limit); then inside the tolerance at +2.5;
        # the other way round (above it, -2.5: counts); yaw away, tail at +2.5: counts
        'raw_pitch': np.array([0.3, 0.3, 0.3, 0.3, 0.0, 0.0, 0.0]),
        'pitch': np.array([0.2, 0.2, 0.2, 0.28, 0.1, 0.0, 0.0]),
        'u_main': np.array([2.5, -2.5, 2.4, 2.5, -2.5, 0.0, 0.0]),
        'raw_yaw': np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5]),
        'yaw': zeros, 'u_tail': np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2.5, -2.5]),
    }
    expected = [True, False, False, False, True, True, False]
    assert at_limit(series, 2.5, 0.05).tolist() == expected
    assert not at_limit(series, 3.0, 0.05).any()      # a higher limit: none is at it
    lanes = {k: np.stack([v, v], axis=1) for k, v in series.items()}
    assert at_limit(lanes, 2.5, 0.05).shape == (7, 2)


def test_batch_lanes_report_the_recovery_of_their_single_run(monkeypatch):
    from trms_afc.simulation import closed_loop
    from trms_afc.simulation import experiments
    monkeypatch.setattr(closed_loop, 'BATCH_CHUNK', 97)
    sc = _scenario(duration=10.0, jerks=[Jerk(time=4.0, duration=0.3)])
    seeds = [3, 9]
    batch = simulate_batch(sc, 'afc', seeds, recovery_since=4.3)
    for i, seed in enumerate(seeds):
        one = simulate(replace(sc, seed=seed), 'afc', recovery_since=4.3)
        for name in ('recovery_s', 'first_return_s', 'at_limit_s'):
            assert batch.metrics[name][i] == pytest.approx(one.metrics[name]), name
        # folded in chunks of 97 samples: what the whole logged series says
        t = one.series['t']
        watched = (t >= 4.3) & (t < 4.3 + 5.0)
        count = np.count_nonzero(at_limit(one.series, sc.u_limit, 0.05) & watched)
        assert one.metrics['at_limit_s'] == pytest.approx(count * sc.control_period)
        assert one.metrics['at_limit_s'] > 0.0    # the jerk leaves it no authority a while
        # on the fly and on the logged series: the same answer
        assert one.metrics['recovery_s'] == pytest.approx(
            experiments.recovery_time(one.series, 4.3))
        assert one.metrics['first_return_s'] == pytest.approx(
            experiments.recovery_time(one.series, 4.3, hold=0.0))
    first, back = batch.metrics['first_return_s'], batch.metrics['recovery_s']
    assert np.all(0.0 < first) and np.all(first <= back) and np.any(np.isfinite(back))
    assert 'recovery_s' not in simulate(sc, 'afc').metrics
