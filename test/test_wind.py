"""
Check the wind model: Dryden scales, turbulence statistics, drag torques, ramps, gusts, jerks.

Reference values are those of shared/notes/model-notes.md ("Wind").
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from trms_afc.physics.wind import drag_torques
from trms_afc.physics.wind import dryden_low_altitude
from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import gust_speed
from trms_afc.physics.wind import Jerk
from trms_afc.physics.wind import jerk_torques
from trms_afc.physics.wind import MAX_PENDING
from trms_afc.physics.wind import smooth_ramp
from trms_afc.physics.wind import WindModel
from trms_afc.physics.wind import WindParams


def _speeds(model, dt, duration, t0=0.0):
    n = int(round(duration / dt))
    out = np.empty(n)
    for k in range(n):
        model.step(t0 + k * dt, dt)
        out[k] = model.speed
    return out


def test_dryden_sigma_and_length_at_one_metre():
    sigma_u, length_u = dryden_low_altitude(1.0, 3.8)
    assert sigma_u == pytest.approx(0.76, rel=0.02)
    assert length_u == pytest.approx(7.8, rel=0.02)


def test_dryden_scaling():
    s1, l1 = dryden_low_altitude(1.0, 3.8)
    s2, l2 = dryden_low_altitude(1.0, 7.6)
    assert s2 == pytest.approx(2.0 * s1)      # sigma_u = 0.1 W20 / (...)^0.4: linear in W20
    assert l2 == pytest.approx(l1)            # L_u depends on height only
    s_hi, l_hi = dryden_low_altitude(10.0, 3.8)
    assert l_hi > l1
    assert s_hi < s1                          # closer to the ground: more turbulent
    with pytest.raises(ValueError, match='height'):
        dryden_low_altitude(0.0, 3.8)


@pytest.mark.parametrize('dt,duration', ((0.02, 4000.0), (0.2, 4000.0)))
def test_turbulence_std_matches_sigma_for_any_dt(dt, duration):
    params = WindParams(ramp_time=0.0)
    model = WindModel(params, seed=11)
    model.set_enabled(True, 0.0)
    turb = _speeds(model, dt, duration) - params.mean_speed
    expected = dryden_low_altitude(params.height, params.mean_speed)[0]
    expected *= params.turbulence_intensity
    assert model.sigma_u == pytest.approx(expected)
    assert float(np.std(turb)) == pytest.approx(expected, rel=0.05)
    assert abs(float(np.mean(turb))) < 0.1 * expected
    # Frozen turbulence: correlation time L_u / V (first-order Dryden filter).
    length_u = dryden_low_altitude(params.height, params.mean_speed)[1]
    lag = int(round(2.0 / dt))
    corr = float(np.corrcoef(turb[:-lag], turb[lag:])[0, 1])
    assert corr == pytest.approx(math.exp(-2.0 * params.mean_speed / length_u), abs=0.06)


def test_drag_torque_tail_at_fan_speed():
    w_pitch, w_yaw = drag_torques(3.8, WindParams(direction_deg=90.0))
    assert w_yaw == pytest.approx(0.075, rel=0.03)
    assert abs(w_pitch) < 1e-12
    _, w_yaw5 = drag_torques(5.0, WindParams(direction_deg=90.0))
    assert w_yaw5 == pytest.approx(0.13, rel=0.03)


def test_drag_torque_main_at_fan_speed():
    w_pitch, w_yaw = drag_torques(3.8, WindParams(direction_deg=0.0))
    assert 0.1 < abs(w_pitch) <= 0.17 * 1.01   # notes: at most about 0.17 N m
    assert w_pitch < 0.0                         # the fan pushes the beam down
    assert w_yaw == 0.0


def test_drag_torque_scales_with_projected_area_and_sign_of_speed():
    p = WindParams(direction_deg=30.0)
    w_pitch, w_yaw = drag_torques(3.0, p)
    p0_pitch, _ = drag_torques(3.0, WindParams(direction_deg=0.0))
    _, p90_yaw = drag_torques(3.0, WindParams(direction_deg=90.0))
    assert w_pitch == pytest.approx(p0_pitch * math.cos(math.radians(30.0)))
    assert w_yaw == pytest.approx(p90_yaw * math.sin(math.radians(30.0)))
    neg = drag_torques(-3.0, p)
    assert neg[0] == pytest.approx(-w_pitch)
    assert neg[1] == pytest.approx(-w_yaw)
    assert drag_torques(6.0, p)[1] == pytest.approx(4.0 * w_yaw)    # quadratic in speed


def test_wind_is_off_until_enabled():
    model = WindModel(WindParams(), seed=1)
    for k in range(100):
        torques = model.step(k * 1e-3, 1e-3)
        assert torques == (0.0, 0.0)
        assert model.speed == 0.0


def test_ramp_in_and_out_are_smooth():
    params = WindParams(turbulence_intensity=0.0, ramp_time=2.0, direction_deg=90.0)
    model = WindModel(params, seed=0)
    dt = 1e-3
    max_slope = math.pi / 2.0 * params.mean_speed / params.ramp_time
    speeds = []
    for k in range(8000):
        t = k * dt
        if k == 1000:
            model.set_enabled(True, t)
        if k == 4000:
            model.set_enabled(False, t)
        if k == 4500:                 # back on in the middle of the ramp-out
            model.set_enabled(True, t)
        model.step(t, dt)
        speeds.append(model.speed)
    speeds = np.array(speeds)
    assert np.all(speeds[:1001] == 0.0)
    assert speeds[3100] == pytest.approx(params.mean_speed)
    assert np.max(np.abs(np.diff(speeds))) <= 1.01 * max_slope * dt
    assert np.all(np.diff(speeds[1000:3001]) >= 0.0)          # monotonic ramp-in
    assert speeds[2000] == pytest.approx(0.5 * params.mean_speed)
    assert speeds[4500] < params.mean_speed
    assert speeds[-1] == pytest.approx(params.mean_speed)


def test_smooth_ramp_shape():
    assert smooth_ramp(-1.0) == 0.0
    assert smooth_ramp(0.0) == 0.0
    assert smooth_ramp(0.5) == pytest.approx(0.5)
    assert smooth_ramp(1.0) == 1.0
    assert smooth_ramp(5.0) == 1.0
    # Zero slope at both ends.
    h = 1e-6
    assert smooth_ramp(h) / h < 1e-4
    assert (1.0 - smooth_ramp(1.0 - h)) / h < 1e-4


def test_same_seed_same_sequence_different_seed_different():
    def run(seed):
        model = WindModel(WindParams(ramp_time=0.5), seed=seed)
        model.set_enabled(True, 0.0)
        return _speeds(model, 1e-3, 3.0)

    a = run(5)
    b = run(5)
    c = run(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.std(a[1000:]) > 0.0


def test_one_cosine_gust_shape():
    g = Gust(time=10.0, speed=1.5, length=2.0)
    v = 4.0
    duration = 2.0 * g.length / v
    assert gust_speed(g, 10.0 + 0.5 * duration, v) == pytest.approx(g.speed)
    assert gust_speed(g, 10.0 + 0.25 * duration, v) == pytest.approx(0.5 * g.speed)
    for t in (0.0, 9.99, 10.0, 10.0 + duration, 10.0 + duration + 0.01, 100.0):
        assert gust_speed(g, t, v) == 0.0
    ts = np.linspace(10.0, 10.0 + duration, 201)
    values = np.array([gust_speed(g, t, v) for t in ts])
    assert np.all(values >= 0.0)
    assert np.all(values <= g.speed + 1e-12)


def test_gust_adds_to_wind_model_speed():
    params = WindParams(turbulence_intensity=0.0, ramp_time=0.0,
                        gusts=[Gust(time=1.0, speed=2.0, length=3.8)])
    model = WindModel(params, seed=0)
    model.set_enabled(True, 0.0)
    dt = 1e-3
    speeds = _speeds(model, dt, 4.0)
    # Duration 2*dm/V = 2 s at 3.8 m/s; peak at t = 2 s.
    assert speeds[500] == pytest.approx(params.mean_speed)
    assert speeds[2000] == pytest.approx(params.mean_speed + 2.0)
    assert speeds[3500] == pytest.approx(params.mean_speed)
    assert np.max(speeds) == pytest.approx(params.mean_speed + 2.0, abs=1e-5)


def test_jerk_pulses_only_in_their_window():
    jerks = [Jerk(time=2.0, pitch_torque=0.15, yaw_torque=0.08, duration=0.2)]
    for t in (0.0, 1.99, 2.0, 2.2, 2.21, 10.0):
        assert jerk_torques(jerks, t) == (0.0, 0.0)
    w_pitch, w_yaw = jerk_torques(jerks, 2.1)
    assert w_pitch == pytest.approx(0.15)
    assert w_yaw == pytest.approx(0.08)
    w_pitch, w_yaw = jerk_torques(jerks, 2.05)
    assert 0.0 < w_pitch < 0.15
    assert w_yaw == pytest.approx(0.08 * math.sin(math.pi * 0.25))
    two = jerks + [Jerk(time=2.0, pitch_torque=-0.05, yaw_torque=0.0, duration=0.2)]
    assert jerk_torques(two, 2.1)[0] == pytest.approx(0.10)


def test_wind_params_validate_names_field():
    with pytest.raises(ValueError, match='mean_speed'):
        WindModel(WindParams(mean_speed=20.0))
    with pytest.raises(ValueError, match='turbulence_intensity'):
        WindParams(turbulence_intensity=-1.0).validate()
    with pytest.raises(ValueError, match='ramp_time'):
        WindParams(ramp_time=math.nan).validate()


def test_set_params_changes_wind_live():
    model = WindModel(WindParams(turbulence_intensity=0.0, ramp_time=0.0), seed=0)
    model.set_enabled(True, 0.0)
    model.step(0.0, 1e-3)
    assert model.speed == pytest.approx(3.8)
    model.set_params(WindParams(mean_speed=2.0, turbulence_intensity=0.0, ramp_time=0.0))
    model.step(1e-3, 1e-3)
    assert model.speed == pytest.approx(2.0)
    with pytest.raises(ValueError, match='mean_speed'):
        model.set_params(WindParams(mean_speed=-1.0))
    assert model.params.mean_speed == 2.0


def test_wind_lanes_equal_one_model_per_seed():
    params = WindParams(ramp_time=0.5, gusts=[Gust(time=0.3, speed=1.0, length=0.5)])
    seeds = [3, 4, 9]
    batch = WindModel(params, seed=seeds)
    singles = [WindModel(params, seed=s) for s in seeds]
    assert batch.lanes == 3
    for m in [batch] + singles:
        m.set_enabled(True, 0.1)
    for k in range(1500):
        t = k * 1e-3
        torques = batch.step(t, 1e-3)
        for i, m in enumerate(singles):
            w = m.step(t, 1e-3)
            assert torques[0][i] == w[0] and torques[1][i] == w[1]
            assert batch.speed[i] == m.speed
    assert len(set(batch.speed.tolist())) == 3               # the seeds differ


def test_passed_gusts_are_dropped_and_at_most_max_pending_wait():
    model = WindModel(WindParams(turbulence_intensity=0.0, ramp_time=0.0), seed=0)
    model.set_enabled(True, 0.0)
    for i in range(MAX_PENDING):
        model.add_gust(Gust(time=0.1 * i, speed=1.0, length=0.5))
    with pytest.raises(ValueError, match=f'{MAX_PENDING} gusts are already scheduled'):
        model.add_gust(Gust(time=5.0, speed=1.0, length=0.5))
    _speeds(model, 1e-3, 0.2)
    assert len(model._gusts) == MAX_PENDING    # none has passed yet (each lasts 0.26 s)
    _speeds(model, 1e-3, 1.0)
    assert model._gusts == []
    model.add_gust(Gust(time=5.0, speed=1.0, length=0.5))   # room again


def test_one_rig_steps_equal_advancing_over_the_same_times():
    # step() has a path of its own for one rig (no arrays): it must give advance()'s numbers.
    params = WindParams(ramp_time=0.5, gusts=[Gust(time=0.3, speed=1.0, length=0.5)])
    stepped = WindModel(params, seed=5)
    advanced = WindModel(params, seed=5)
    times = np.arange(1500) * 1e-3
    for m in (stepped, advanced):
        m.set_enabled(True, 0.1)
    speeds, w_pitch, w_yaw = [], [], []
    for t in times[:700]:
        w = stepped.step(float(t), 1e-3)
        speeds.append(stepped.speed)
        w_pitch.append(w[0])
        w_yaw.append(w[1])
    stepped.set_params(replace(params, mean_speed=5.0))
    advanced_out = [advanced.advance(times[:700], 1e-3)]
    advanced.set_params(replace(params, mean_speed=5.0))
    for t in times[700:]:
        w = stepped.step(float(t), 1e-3)
        speeds.append(stepped.speed)
        w_pitch.append(w[0])
        w_yaw.append(w[1])
    advanced_out.append(advanced.advance(times[700:], 1e-3))
    got = np.array([speeds, w_pitch, w_yaw])
    want = np.concatenate([np.array(part)[:, :, 0] for part in advanced_out], axis=1)
    assert np.array_equal(got, want)
    assert stepped.speed == advanced.speed and not stepped._gusts and not advanced._gusts
    assert isinstance(stepped.speed, float) and isinstance(stepped.torques[0], float)
