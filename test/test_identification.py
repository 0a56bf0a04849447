"""The identification core: what it can tell apart, how it cuts a record, what it recovers."""

from dataclasses import replace
import math

import numpy as np
import pytest

from trms_afc.physics.plant import make_params
from trms_afc.physics.plant import Plant
from trms_afc.physics.plant import PRESETS
from trms_afc.simulation import identification as ident
from trms_afc.tools import identification_check as check


def _voltages(n, dt, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    u_main = 1.0 + 0.8 * np.sin(0.9 * t) + 0.3 * np.sin(3.1 * t + rng.uniform(0, 6))
    u_tail = 0.7 * np.sin(0.6 * t + 1.0) + 0.4 * np.sin(2.3 * t)
    return u_main, u_tail


def _run(params, u_main, u_tail, dt):
    plant = Plant(params, dt)
    out = []
    for a, b in zip(u_main, u_tail):
        out.append((plant.x[0], plant.x[2]))
        plant.step(a, b)
    return np.array(out)


def test_only_the_thrust_per_volt_is_seen_so_k1_stays_at_the_base():
    # k1 -> c k1 with a1 -> a1 / c^2, b1 -> b1 / c (and the same for the tail) flies the
    # same beam: this is why a1, b1, a2, b2 are fitted and k1, k2 are not.
    p = PRESETS['paper']
    c1, c2 = 1.3, 0.75
    q = replace(p, k1=p.k1 * c1, a1=p.a1 / c1 ** 2, b1=p.b1 / c1,
                k2=p.k2 * c2, a2=p.a2 / c2 ** 2, b2=p.b2 / c2)
    u_main, u_tail = _voltages(4000, 2e-3)
    np.testing.assert_allclose(_run(q, u_main, u_tail, 2e-3), _run(p, u_main, u_tail, 2e-3),
                               atol=1e-9)
    for k, v in ident.thrust_per_volt({}, p).items():
        assert ident.thrust_per_volt({}, q)[k] == pytest.approx(v)


def test_rates_are_exact_on_a_cubic():
    dt = 2e-3
    t = np.arange(2000) * dt
    angle = 0.1 + 0.5 * t - 0.3 * t ** 2 + 0.05 * t ** 3
    rate = ident.rates(angle, dt, 0.1)
    np.testing.assert_allclose(rate[100:-100], (0.5 - 0.6 * t + 0.15 * t ** 2)[100:-100],
                               atol=1e-9)


def test_the_record_goes_on_a_uniform_grid_and_marks_gaps():
    t = np.concatenate([np.arange(0, 10, 0.002), np.arange(10.2, 40, 0.002)])
    series = {'t': t, 'pitch': np.sin(t), 'yaw': np.cos(t), 'applied_main': np.floor(t),
              'applied_tail': -np.floor(t)}
    series['pitch'][5] = np.nan          # a row without an angle is dropped
    rec = ident.record_from_series(series)
    assert rec.dt == pytest.approx(0.002) and np.all(np.diff(rec.t) > 0)
    np.testing.assert_allclose(rec.pitch[1000:4000], np.sin(rec.t[1000:4000]), atol=1e-5)
    assert rec.u_main[int(3.5 / 0.002)] == pytest.approx(3.0)   # held since t = 3
    in_gap = (rec.t > 9.997) & (rec.t < 10.199)     # held from the sample at 9.998 s
    assert not rec.gapless[in_gap].any() and rec.gapless[~in_gap].all()
    settings = ident.FitSettings(segment=5.0, warmup=2.0, train_fraction=1.0)
    starts = ident.segment_starts(rec, settings, 'train')
    for s in starts:      # no segment or warm-up crosses the gap
        window = rec.t[s - 1000:s + 2500]
        assert not ((window[0] < 10.1) & (window[-1] > 10.1))
    assert rec.t[starts[0]] == pytest.approx(2.0)
    assert rec.t[starts[1]] == pytest.approx(7.0, abs=0.01) or rec.t[starts[1]] > 10.2


def test_a_stall_late_in_the_run_moves_the_held_out_part_instead_of_emptying_it():
    # 60 s with a 0.1 s stall at 50 s: split by time, the last quarter (45-60 s) had no
    # segment left after the stall's warm-up and the fit was checked on nothing.
    t = np.concatenate([np.arange(0, 50, 0.002), np.arange(50.1, 60, 0.002)])
    rec = ident.record_from_series({'t': t, 'pitch': np.sin(t), 'yaw': np.cos(t),
                                    'applied_main': t * 0, 'applied_tail': t * 0})
    settings = ident.FitSettings()
    train = ident.segment_starts(rec, settings, 'train')
    test = ident.segment_starts(rec, settings, 'test')
    assert len(train) >= 3 and len(test) >= 1
    assert max(train) < min(test)                  # the held-out part comes last
    assert not set(train) & set(test)
    full = ident.record_from_series({'t': np.arange(0, 60, 0.002),
                                     'pitch': np.zeros(30000), 'yaw': np.zeros(30000),
                                     'applied_main': np.zeros(30000),
                                     'applied_tail': np.zeros(30000)})
    # without a gap: 9 segments after the 12 s warm-up, 6 fitted and 3 held out
    assert [len(ident.segment_starts(full, settings, p)) for p in ('train', 'test')] == [6, 3]


def test_a_record_too_short_is_refused_with_what_to_do():
    t = np.arange(0, 8, 0.002)
    rec = ident.record_from_series({'t': t, 'pitch': t * 0, 'yaw': t * 0,
                                    'applied_main': t * 0, 'applied_tail': t * 0})
    with pytest.raises(ValueError, match='too short .* record a longer run'):
        ident.identify(rec, PRESETS['paper'])


def test_a_record_without_applied_voltages_is_refused():
    t = np.arange(0, 30, 0.002)
    nan = np.full(t.shape, np.nan)
    with pytest.raises(ValueError, match='applied voltages'):
        ident.record_from_series({'t': t, 'pitch': t, 'yaw': t, 'applied_main': nan,
                                  'applied_tail': nan})


def test_a_drawn_plant_is_recovered_from_a_wrong_start():
    # The closed loop with rig sensing (4096 counts, 0.3 mrad noise) and encoder offsets;
    # the start is the paper preset with every drawn parameter 1.4 x.
    row = check.run_draw(7, ros=False, out=None, guess_factor=1.4)
    assert row['within'], row
    assert max(row['held_out_percent_of_range'].values()) <= check.HELD_OUT_LIMIT


def test_a_fit_stuck_above_restart_rmse_is_done_again_from_the_base():
    truth, offsets = check.draw(3)
    record = check.record_sim(truth, offsets, 3, duration=30.0)
    guess = make_params('paper', {n: 1.4 for n in check.DRAWN})
    quick = ident.FitSettings(max_nfev=2)      # stopped early: far from the noise floor
    base = PRESETS['paper']
    plain = ident.identify(record, base, guess, replace(quick, restart_rmse=math.inf))
    assert not plain.restarted and max(plain.train_rmse.values()) > quick.restart_rmse
    from_base = ident.identify(record, base, None, quick)
    chosen = ident.identify(record, base, guess, replace(quick, restart_rmse=0.0))

    def cost(fit):
        return sum(v * v for v in fit.train_rmse.values())
    best = min((plain, from_base), key=cost)
    assert chosen.values == best.values
    assert chosen.restarted == (best is from_base)


def test_the_ros_excitation_sets_the_gains_the_simulated_one_flies(tmp_path):
    from trms_afc.schema.controller_parameters import gain_values
    from trms_afc.schema.controller_parameters import gains
    params = gain_values(check.pid.default_gains(), 'pid')
    params.update(check.excitation_parameters())
    assert gains(params, 'pid') == check.excitation_gains()
    assert set(check.excitation_parameters()) == {'pid.pitch.rotor_lead', 'pid.yaw.rotor_lead'}
    cmd = check.bringup_command(tmp_path / 'rig.yaml', tmp_path / 'out')
    for name, value in check.excitation_parameters().items():
        assert f'afc_controller:{name}={value}' in cmd
