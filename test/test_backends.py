"""Tests of trms_afc.backends: the simulated rig and its real-time pacing."""

import math

import pytest

from trms_afc.base import jit
from trms_afc.schema.driver_parameters import make_backend
from trms_afc.rig.sim_backend import Pacer
from trms_afc.rig.sim_backend import SimBackend
from trms_afc.physics.sensing import SensingParams
from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import Jerk
from trms_afc.physics.wind import WindParams


def run(backend, seconds: float) -> None:
    """Advance ``backend`` by ``seconds`` in ticks short enough never to stall."""
    for _ in range(int(round(seconds / 0.01))):
        backend.advance(0.01)


@pytest.fixture
def rig():
    backend = SimBackend()
    backend.open()
    return backend


def test_pacer_carries_the_remainder():
    pacer = Pacer(step=1e-3, max_catch_up=0.1)
    assert [pacer.steps_for(0.0015) for _ in range(4)] == [1, 2, 1, 2]
    assert pacer.steps == 6 and pacer.stalls == 0
    assert pacer.steps_for(-1.0) == 0


def test_pacer_caps_a_stall_and_counts_it():
    pacer = Pacer(step=1e-3, max_catch_up=0.05)
    assert pacer.steps_for(2.0) == 50
    assert pacer.stalls == 1
    assert pacer.dropped_time == pytest.approx(1.95)
    assert pacer.steps_for(0.002) == 2


def test_pacer_rejects_a_bad_step():
    with pytest.raises(ValueError):
        Pacer(step=0.0, max_catch_up=0.1)


def test_write_clamps_and_maps_nan_to_zero(rig):
    assert rig.write(10.0, -10.0) == (2.5, -2.5)
    assert rig.write(math.nan, 1.0) == (0.0, 1.0)
    assert rig.write(-math.inf, 0.5) == (-2.5, 0.5)


def test_closed_backend_ignores_writes_and_safe_stop_zeroes():
    backend = SimBackend()
    assert backend.write(1.0, 1.0) == (0.0, 0.0)
    backend.open()
    backend.write(1.0, 1.0)
    backend.safe_stop()
    assert backend.u == (0.0, 0.0)
    backend.write(1.0, 1.0)
    backend.close()
    assert backend.u == (0.0, 0.0) and not backend.is_open


def test_advance_runs_whole_plant_steps(rig):
    assert rig.advance(0.0105) == 10
    assert rig.time == pytest.approx(0.010)
    assert rig.advance(0.0005) == 1
    assert rig.time == pytest.approx(0.011)


def test_read_is_quantised_and_stable_between_steps():
    backend = SimBackend(sensing_params=SensingParams(noise_std=0.0))
    backend.open()
    backend.write(2.0, 1.0)
    run(backend, 1.0)
    first = backend.read()
    assert backend.read() is first
    resolution = SensingParams().resolution
    assert first.pitch / resolution == pytest.approx(round(first.pitch / resolution))
    truth = backend.truth()
    assert abs(first.pitch - truth.pitch) <= resolution
    assert truth.pitch > 0.0 and truth.yaw != 0.0


def test_ideal_sensing_reports_the_truth():
    backend = SimBackend(sensing_params=SensingParams(ideal=True))
    backend.open()
    backend.write(1.0, 1.0)
    run(backend, 0.5)
    assert backend.read() == backend.truth()


def test_wind_disturbs_after_the_ramp(rig):
    rig.set_wind_params(WindParams(ramp_time=0.1))
    rig.advance(0.05)
    assert rig.disturbance == (0.0, 0.0)
    rig.set_wind_enabled(True)
    run(rig, 0.5)
    assert rig.wind_enabled and rig.wind_speed > 1.0
    assert rig.disturbance[0] < 0.0 < rig.disturbance[1]


def test_jerk_pulses_and_is_forgotten(rig):
    rig.advance(0.1)
    rig.add_jerk(Jerk(time=rig.time, pitch_torque=0.2, yaw_torque=0.1, duration=0.1))
    rig.advance(0.05)
    assert rig.disturbance[0] == pytest.approx(0.2, rel=0.05)
    rig.advance(0.1)
    assert rig.disturbance == (0.0, 0.0) and rig.jerks == []


def test_gust_adds_speed_when_the_fan_is_on(rig):
    rig.set_wind_params(WindParams(ramp_time=0.0, turbulence_intensity=0.0, mean_speed=2.0))
    rig.set_wind_enabled(True)
    rig.advance(0.1)
    calm = rig.wind_speed
    rig.add_gust(Gust(time=rig.time, speed=1.5, length=1.0))
    run(rig, 0.5)
    assert rig.wind_speed == pytest.approx(calm + 1.5, abs=0.05)


def test_set_sensing_and_catch_up_live(rig):
    rig.set_sensing(SensingParams(counts_per_rev=1024))
    assert rig.sensor.params.counts_per_rev == 1024
    rig.set_max_catch_up(0.01)
    assert rig.advance(1.0) == 10


def test_make_backend():
    assert isinstance(make_backend('sim', plant_dt=2e-3), SimBackend)
    with pytest.raises(ValueError, match='unknown'):
        make_backend('lqr_rig')


def test_make_backend_builds_every_backend_from_the_driver_parameters():
    from trms_afc.schema import common
    from trms_afc.schema import driver_parameters
    values = dict(common.defaults(driver_parameters.DRIVER_PARAMS), plant_dt=2e-3, u_limit=2.0)
    sim = make_backend('sim', params=values)
    assert sim.plant.dt == 2e-3 and sim.u_limit == 2.0
    assert make_backend('sim', params=values, plant_dt=1e-3).plant.dt == 1e-3
    values.update({'serial.port': '/dev/ttyTRMS', 'comedi.device': '/dev/comedi3',
                   'hardware.retries': 5})
    serial = make_backend('serial', params=values)
    assert serial.config.port == '/dev/ttyTRMS' and serial.u_limit == 2.0
    assert serial.hardware.retries == 5 and not serial.is_open
    comedi = make_backend('comedi', params=values)
    assert comedi.config.device == '/dev/comedi3' and not comedi.is_open


def test_make_backend_keeps_the_sim_style_call_for_real_rigs():
    from trms_afc.physics.plant import make_params
    backend = make_backend('serial', plant_params=make_params(overrides={'u_limit': 1.5}),
                           plant_dt=1e-3, wind_params=WindParams(), seed=3, max_catch_up=0.1,
                           sensing_params=SensingParams(velocity_cutoff_hz=10.0))
    assert backend.u_limit == 1.5 and backend.config.port == '/dev/ttyACM0'


def test_sim_readings_are_stamped_and_counted(rig):
    first = rig.read()
    assert rig.read() is first and first.seq == 1
    rig.advance(0.002)
    second = rig.read()
    assert second.seq == 2 and second.stamp >= first.stamp
    assert not second.stale and not second.implausible
    assert rig.status()['reads'] == 2 and rig.status()['plant_steps'] == 2
    assert rig.capabilities().supports_disturbances and rig.armed


def test_reading_equality_ignores_stamp_and_seq():
    from trms_afc.rig.contract import Reading
    assert Reading(1.0, 2.0, 3.0, 4.0, stamp=5.0, seq=6) == Reading(1.0, 2.0, 3.0, 4.0)
    assert Reading(1.0, 2.0, 3.0, 4.0, stale=True) != Reading(1.0, 2.0, 3.0, 4.0)


# In a fresh process: which kernels have machine code (and for how many signatures) once the
# backend is open (with ideal sensing), and once a driver has ticked it with commands, wind,
# a gust, a jerk and sensing switched to the encoder model.
_PRIMED = """
from dataclasses import replace
import time
from trms_afc.base import jit
from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import Jerk
from trms_afc.safety.driver_core import DriverCore
from trms_afc.schema import driver_parameters
values = {spec.name: spec.default for spec in driver_parameters.DRIVER_PARAMS}
values['sensing.ideal'] = True       # switched off live below
backend = driver_parameters.make_backend('sim', values)
core = DriverCore(backend, driver_parameters.driver_settings(values), log=lambda *a: None)
backend.open()
after_open = jit.loaded()
print(backend.time, backend.status()['plant_steps'], backend.read().seq, backend.jerks)
backend.set_sensing(replace(backend.sensor.params, ideal=False))
backend.set_wind_enabled(True)
backend.add_gust(Gust(0.01, 1.0, 0.5))
backend.add_jerk(Jerk(0.01))
for k in range(60):
    core.command(((-1) ** k * 3.0, 0.4))
    time.sleep(0.002)
    core.tick(time.monotonic())
print(backend.status()['plant_steps'] > 60, backend.wind_speed > 0.0)
print(jit.gained(after_open))
"""


@pytest.mark.skipif(not jit.ENABLED, reason='TRMS_JIT=0: nothing is loaded')
def test_open_loads_every_kernel_a_tick_reaches_and_changes_nothing(fresh_python):
    # A kernel first called in a tick would compile there on the first run after a change
    # (seconds): the driver would take its stalled loop as hung (SimBackend.prime).
    assert fresh_python(_PRIMED).splitlines() == ['0.0 0 1 []', 'True True', '[]']
