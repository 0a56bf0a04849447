"""Check the linear pitch-loop analysis against the plant's own equations and simulation."""

from dataclasses import replace
import math

import numpy as np
import pytest

from trms_afc.control import pid
from trms_afc.physics.plant import derivatives
from trms_afc.physics.plant import hover_voltage
from trms_afc.physics.plant import PRESETS
from trms_afc.control.reference import ReferenceSpec
from trms_afc.physics.wind import Jerk
from trms_afc.simulation import linear
from trms_afc.simulation.closed_loop import Scenario
from trms_afc.simulation.closed_loop import simulate
from trms_afc.simulation.tuning import SPACE

PAPER = PRESETS['paper']
ZERO = pid.PidAxisGains(kp=0.0, ki=0.0, kd=0.0)
# The PID shipped before round 6 (docs/tuning_round5_shipped.json): the best held-out score,
# and a limit cycle in calm air.
ROUND5 = pid.PidAxisGains(kp=1.18, ki=66.6, kd=18.6, derivative_cutoff_hz=5.98)


@pytest.mark.parametrize('psi0', [0.0, 0.2, 0.4])
def test_the_plant_rows_are_the_jacobian_of_the_plant_equations(psi0):
    u0 = hover_voltage(psi0, PAPER)
    x0 = np.array([psi0, 0.0, 0.0, 0.0, PAPER.k1 * u0 / PAPER.T10, 0.0, 0.0])
    # pitch, pitch rate, tau1 of the plant's state; and the main voltage
    columns = {0: 0, 1: 1, 2: 4}
    a = linear.closed_loop_matrix(ZERO, psi0, PAPER)
    h = 1e-6

    def rhs(x, u):
        d = derivatives(0.0, x, (u, 0.0), (0.0, 0.0), PAPER)
        return np.array([d[0], d[1], d[4]])

    assert np.allclose(rhs(x0, u0), 0.0, atol=1e-12)      # a balance: hover holds psi0
    for ours, theirs in columns.items():
        step = np.zeros(7)
        step[theirs] = h
        jacobian = (rhs(x0 + step, u0) - rhs(x0 - step, u0)) / (2.0 * h)
        assert a[:3, ours] == pytest.approx(jacobian, rel=1e-6, abs=1e-9), ours
    by_u = (rhs(x0, u0 + h) - rhs(x0, u0 - h)) / (2.0 * h)
    # u reaches tau1 through the Pade state w: applied = -u + 2 w
    assert 0.5 * a[2, 6] == pytest.approx(by_u[2], rel=1e-6)


@pytest.mark.parametrize('psi0', [0.0, 0.4])
def test_the_yaw_rows_are_the_jacobian_of_the_plant_equations_with_pitch_held(psi0):
    u0 = hover_voltage(psi0, PAPER)
    tau1 = PAPER.k1 * u0 / PAPER.T10
    m1 = PAPER.a1 * tau1 * tau1 + PAPER.b1 * tau1
    ratio = PAPER.T0 / PAPER.Tp
    z = PAPER.kc * (1.0 - ratio) * m1                      # eq (10) at steady state
    # the tail voltage that holds the yaw still against the cross reaction kc m1
    trial = derivatives(0.0, (psi0, 0.0, 0.0, 0.0, tau1, 0.0, z), (u0, 0.0), (0.0, 0.0),
                        PAPER)
    assert trial[3] == pytest.approx(-PAPER.kc * m1 / PAPER.I2)
    inertia, viscous, stiffness, dm, k, t0, t1 = linear.axis_model('yaw', psi0, PAPER)
    tau2 = next(t for t in np.linspace(-1.0, 1.0, 200001)
                if PAPER.a2 * abs(t) * t + PAPER.b2 * t >= PAPER.kc * m1)
    assert dm == pytest.approx(2.0 * PAPER.a2 * abs(tau2) + PAPER.b2, rel=1e-3)
    u2 = tau2 * PAPER.T20 / PAPER.k2
    x0 = np.array([psi0, 0.0, 0.0, 0.0, tau1, tau2, z])
    a = linear.closed_loop_matrix(ZERO, psi0, PAPER, axis='yaw')
    h = 1e-6

    def rhs(x):
        d = derivatives(0.0, x, (u0, u2), (0.0, 0.0), PAPER)
        return np.array([d[2], d[3], d[5]])

    for ours, theirs in {0: 2, 1: 3, 2: 5}.items():
        step = np.zeros(7)
        step[theirs] = h
        jacobian = (rhs(x0 + step) - rhs(x0 - step)) / (2.0 * h)
        assert a[:3, ours] == pytest.approx(jacobian, rel=1e-3, abs=1e-6), ours
    with pytest.raises(ValueError, match='axis'):
        linear.axis_model('roll', 0.0, PAPER)


def test_without_gains_the_loop_has_the_beam_pendulum_and_the_motor_lag():
    a = linear.closed_loop_matrix(ZERO, 0.0, PAPER)
    values = np.linalg.eigvals(a)
    pendulum = [v for v in values if v.imag > 0.0]
    assert len(pendulum) == 1
    assert abs(pendulum[0]) == pytest.approx(math.sqrt(PAPER.Mg / PAPER.I1), rel=1e-9)
    assert np.any(np.isclose(values, -PAPER.T10 / PAPER.T11))


def test_the_lead_lag_of_a_pid_enters_as_the_kernel_writes_it():
    gains = pid.PidAxisGains(kp=2.0, ki=5.0, kd=3.0, rotor_lead=0.3, rotor_lead_filter=0.1)
    a = linear.closed_loop_matrix(gains, 0.2, PAPER)
    _, _, _, _, k, _, t1 = linear.axis_model('pitch', 0.2, PAPER)
    ratio = 3.0
    # lag' = (u - lag) / filter, u = -kp angle + ki integral - kd v
    assert a[7, [0, 3, 4, 7]] == pytest.approx([-20.0, 50.0, -30.0, -10.0])
    # tau1 sees -(ratio u + (1 - ratio) lag) through the Pade state's -1 + 2 w
    assert a[2, 7] == pytest.approx(-k * (1.0 - ratio) / t1)
    plain = linear.closed_loop_matrix(replace(gains, rotor_lead=0.0), 0.2, PAPER)
    assert a[2, 0] == pytest.approx(ratio * plain[2, 0])
    # lead = filter is no stage: the loop's modes are those without it, and the lag's own
    unity = linear.closed_loop_matrix(replace(gains, rotor_lead=0.1), 0.2, PAPER)
    np.testing.assert_allclose(unity[:7, :7], plain[:7, :7])
    assert sorted(np.linalg.eigvals(unity).real) == pytest.approx(
        sorted(np.linalg.eigvals(plain).real))


def test_least_damped_counts_an_unstable_mode_and_skips_what_the_sampling_cannot_hold():
    delay = linear.LoopDelay(control_period=2e-3)
    fast = math.pi / 2e-3 * 3.0
    a = np.diag([-1.0, -fast])
    a[0, 1] = 0.0
    assert linear.least_damped(a, delay) == (1.0, 0.0)
    wobble = np.array([[0.1, 2.0], [-2.0, 0.1]])            # growing at 2 rad/s
    zeta, freq = linear.least_damped(wobble, delay)
    assert zeta < 0.0 and freq == pytest.approx(2.0 / (2.0 * math.pi))


def test_round5s_pid_oscillates_where_the_linear_loop_says_and_a_damped_one_settles():
    """The linear model's least damped mode is the one the nonlinear rig shows in calm air."""
    shipped = pid.default_gains()
    psi0 = 0.4
    found = linear.damping(ROUND5, PAPER, points=(psi0,))
    damped = pid.PidAxisGains(kp=0.1, ki=11.75, kd=4.55, derivative_cutoff_hz=50.0)
    assert linear.damping(damped, PAPER)['zeta'] > 0.05
    cycling = linear.calm_swing(replace(shipped, pitch=ROUND5), pitch=psi0)
    settling = linear.calm_swing(replace(shipped, pitch=damped), pitch=psi0)
    assert cycling['peak_hz'] == pytest.approx(found['frequency_hz'], rel=0.15)
    assert found['zeta'] < 0.0
    assert cycling['decay'] > 0.7 and cycling['swing_rad'] > 0.01     # a limit cycle
    assert settling['decay'] < 0.5                                   # dies out


def test_a_yaw_loop_the_analysis_finds_unstable_on_a_drawn_plant_limit_cycles_there():
    from trms_afc.physics.plant import make_params
    from trms_afc.simulation.monte_carlo import draw_variants
    round6 = pid.PidGains(
        pitch=pid.PidAxisGains(kp=0.676, ki=23.9, kd=10.2, derivative_cutoff_hz=12.4),
        yaw=pid.PidAxisGains(kp=15.0, ki=62.7, kd=14.5, derivative_cutoff_hz=1.66))
    scales = draw_variants(linear.DRAWS, 0.2, linear.DRAW_SEED).scales
    found = [linear.damping(round6.yaw, make_params('paper', scale), axis='yaw')
             for scale in scales]
    worst = min(range(len(scales)), key=lambda i: found[i]['zeta'])
    assert found[worst]['zeta'] < 0.0
    sc = Scenario(name='calm', duration=60.0, plant_scale=scales[worst], pid_gains=round6,
                  reference_pitch=ReferenceSpec('constant', 0.0, 20.0, 0.4, 0.0),
                  reference_yaw=ReferenceSpec('constant'), jerks=[Jerk(10.0, 0.0, 0.02, 0.2)])
    series = simulate(sc, 'pid', ideal_sensing=True).series
    t, e = series['t'], series['raw_yaw'] - series['yaw']

    def swing(a, b):
        part = e[(t >= a) & (t < b)]
        return np.max(np.abs(part - np.mean(part)))

    assert swing(45.0, 60.0) > 0.01 and swing(45.0, 60.0) / swing(30.0, 45.0) > 0.8
    late = e[t >= 30.0] - np.mean(e[t >= 30.0])
    peak = np.fft.rfftfreq(late.size, t[1] - t[0])[np.argmax(np.abs(np.fft.rfft(late))[1:]) + 1]
    assert peak == pytest.approx(found[worst]['frequency_hz'], rel=0.2)


def test_the_shipped_pid_is_stable_on_every_plant_it_was_held_to_and_settles_in_calm_air():
    from trms_afc.simulation.tuning import damping_plants
    shipped = pid.default_gains()
    for axis in ('pitch', 'yaw'):                       # round 8's requirement
        for plant in damping_plants(PAPER, 20):
            assert linear.damping(getattr(shipped, axis), plant, axis=axis)['zeta'] > 0.0
    # the pitch loop on every plant of the Monte Carlo, where round 5's was mostly unstable
    assert linear.damping_over_draws(shipped.pitch)['min'] > 0.0
    assert linear.damping_over_draws(ROUND5)['unstable'] > 50
    calm = linear.calm_swing(shipped)
    assert calm['decay'] < 0.7 and calm['swing_rad'] < 0.01
    from trms_afc.control import afc
    assert linear.calm_swing(afc.default_gains())['swing_rad'] < 1e-3   # the AFC as well


def test_no_pid_in_the_tuning_box_damps_the_beam_as_an_acceleration_term_does():
    box = dict(SPACE['pid'])
    gains, zeta = linear.most_damped(box, PAPER, maxiter=60)
    for name, (lo, hi) in box.items():
        assert lo * (1 - 1e-9) <= gains[name] <= hi * (1 + 1e-9)
    assert zeta == pytest.approx(linear.damping(pid.PidAxisGains(**gains), PAPER)['zeta'])
    assert zeta > linear.damping(pid.default_gains().pitch, PAPER)['zeta']
    assert zeta > linear.damping(ROUND5, PAPER)['zeta']
    assert zeta < 0.2
    with_acceleration, zeta_dd = linear.most_damped(dict(box, kdd=(0.01, 200.0)), PAPER,
                                                    maxiter=60)
    assert zeta_dd > 2.0 * zeta and 'kdd' in with_acceleration


def test_trms_tune_damping_prints_the_table_and_writes_a_record_experiments_can_fly(
        tmp_path, capsys):
    from trms_afc.simulation import tuning
    from trms_afc.simulation.records import read_record
    out = tmp_path / 'damped.json'
    assert tuning.main(['--damping', str(out)]) == 0
    text = capsys.readouterr().out
    assert '| shipped |' in text and '| most damped pid |' in text
    assert ' / 0 | ' in text.split('| shipped |')[1].splitlines()[0]   # stable on every draw
    assert 'The AFC flown the same way' in text
    assert 'The yaw loop of the shipped PID' in text
    gains = read_record(out)['pid']['pitch']
    outside = {'windup_share', 'rotor_lead', 'rotor_lead_filter'}     # the shipped's
    assert set(gains) == set(SPACE['pid']) | outside
    for name in outside:
        assert gains[name] == getattr(pid.default_gains().pitch, name)
    assert tuning.recorded_gains(str(out))['pid'].pitch == pid.PidAxisGains(**gains)
