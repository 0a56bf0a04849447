"""
The backend contract of ``backends``: the same tests on every backend.

``sim`` is the simulated rig; ``serial`` is the microcontroller bridge against the firmware
emulator on a pseudo-terminal; ``comedi`` is the PCI-1711 backend with a fake ``comedi``
module (``fake_comedi``). Every backend is built the way the driver builds it: with
``make_backend(name, params=...)`` from the driver's parameter values. ``device_volts``
is what the motors get, seen from the rig's side.
"""

import math
import sys
import time

from fake_comedi import FakeComedi
import pytest

from trms_afc.schema import common
from trms_afc.schema import driver_parameters
from trms_afc.rig.contract import Capabilities
from trms_afc.rig.contract import DisturbanceInjection
from trms_afc.schema.driver_parameters import make_backend
from trms_afc.rig.contract import Reading
from trms_afc.rig.contract import RigBackend
from trms_afc.rig.contract import STATUS_KEYS
from trms_afc.rig.emulator import Emulator
from trms_afc.physics.sensing import SensingParams
from trms_afc.physics.wind import WindParams

KINDS = ('sim', 'serial', 'comedi')
WATCHDOG = {'sim': False, 'serial': True, 'comedi': False}
VOLT_TOLERANCE = 3e-3   # 1 mV frame resolution; 5 V / 4095 on the card


class Rig:
    """A backend under test and a view of its motors from the rig's side."""

    def __init__(self, kind: str, backend, device_volts):
        self.kind = kind
        self.backend = backend
        self.device_volts = device_volts

    def settle(self) -> None:
        """Let a command reach the motors (the serial link sends it with the next read)."""
        self.backend.advance(1e-3)
        self.backend.read()

    def wait_for_volts(self, volts, timeout: float = 0.2) -> bool:
        """Wait until the motors get ``volts``; return whether they did."""
        deadline = time.monotonic() + timeout
        while True:
            if all(abs(a - b) < VOLT_TOLERANCE for a, b in zip(self.device_volts(), volts)):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(1e-3)

    def drive(self, seconds: float) -> Reading:
        """Run the loop as the driver does (advance, read) for ``seconds``; return the last."""
        start = last = time.monotonic()
        reading = None
        while last - start < seconds:
            now = time.monotonic()
            self.backend.advance(now - last)
            last = now
            reading = self.backend.read()
            time.sleep(2e-3)
        return reading


def build(kind: str, tmp_path, monkeypatch, request, **overrides) -> Rig:
    """Build backend ``kind`` from the driver's parameter defaults with ``overrides``."""
    values = dict(common.defaults(driver_parameters.DRIVER_PARAMS), **overrides)
    values['hardware.stale_latency'] = 0.05  # a loaded test machine is no slow device
    # These tests are about what a write and a read do, on a rig at rest: no wait for it to
    # be at rest after the zeroing unless asked (test_real_rigs_hold_0_v_...).
    if 'hardware.rest_time' not in overrides:
        values['hardware.rest_time'] = 0.0
    if kind == 'sim':
        backend = make_backend('sim', params=values)
        rig = Rig(kind, backend, lambda: backend.u)
    elif kind == 'serial':
        emulator = Emulator(str(tmp_path / 'ttyTRMS')).start()
        request.addfinalizer(emulator.stop)
        values['serial.port'] = emulator.link
        backend = make_backend('serial', params=values)
        rig = Rig(kind, backend, lambda: emulator.outputs)
    else:
        fake = FakeComedi()
        monkeypatch.setitem(sys.modules, 'comedi', fake)
        device = tmp_path / 'comedi0'
        device.touch()
        values['comedi.device'] = str(device)
        backend = make_backend('comedi', params=values)
        rig = Rig(kind, backend, lambda: fake.motor_volts)
    request.addfinalizer(backend.close)
    return rig


@pytest.fixture(params=KINDS)
def rig(request, tmp_path, monkeypatch):
    return build(request.param, tmp_path, monkeypatch, request)


def test_open_and_close_are_idempotent_and_leave_0_volts(rig):
    b = rig.backend
    assert b.write(1.0, 1.0) == (0.0, 0.0) and not b.is_open
    b.open()
    b.open()
    assert b.is_open and b.armed
    assert rig.wait_for_volts((0.0, 0.0))
    assert b.write(1.0, -0.5) == (1.0, -0.5)
    rig.settle()
    assert rig.wait_for_volts((1.0, -0.5))
    b.close()
    assert not b.is_open
    assert rig.wait_for_volts((0.0, 0.0), timeout=0.0)
    b.close()
    assert b.write(1.0, 1.0) == (0.0, 0.0)
    b.open()
    assert rig.wait_for_volts((0.0, 0.0), timeout=0.0) and b.read().seq >= 1


def test_write_clamps_and_maps_nan_to_0_volts(rig):
    b = rig.backend
    b.open()
    assert b.write(10.0, -10.0) == (2.5, -2.5)
    rig.settle()
    assert rig.wait_for_volts((2.5, -2.5))
    assert b.write(math.nan, 1.0) == (0.0, 1.0)
    rig.settle()
    assert rig.wait_for_volts((0.0, 1.0))
    assert b.write(-math.inf, math.nan) == (-2.5, 0.0)


def test_safe_stop_never_raises_and_zeroes_the_motors(rig):
    b = rig.backend
    b.safe_stop()
    b.open()
    b.write(2.0, 2.0)
    rig.settle()
    assert rig.wait_for_volts((2.0, 2.0))
    b.safe_stop()
    assert rig.wait_for_volts((0.0, 0.0))
    assert b.armed, 'safe_stop does not disarm: the next write applies'
    assert b.write(0.5, 0.0) == (0.5, 0.0)
    b.close()
    b.safe_stop()


def test_readings_are_stamped_counted_and_flagged(rig):
    b = rig.backend
    b.open()
    first = b.read()
    assert isinstance(first, Reading)
    assert all(math.isfinite(v) for v in (first.pitch, first.pitch_rate, first.yaw,
                                          first.yaw_rate))
    assert first.stamp <= time.monotonic() and first.seq >= 1
    assert first.stale is False and first.implausible is False
    # A device that has not sampled again yet (a loaded machine can hold the emulator's
    # thread back) answers with the same sample: flagged stale, not counted as new.
    deadline = time.monotonic() + 1.0
    while True:
        time.sleep(3e-3)
        b.advance(3e-3)
        second = b.read()
        if second.seq != first.seq or time.monotonic() > deadline:
            break
        assert second.stale
    assert second.seq > first.seq and second.stamp > first.stamp
    assert b.status()['reads'] >= 2


def test_the_motors_move_the_beam(rig):
    b = rig.backend
    b.open()
    start = b.read()
    assert abs(start.pitch) < 0.01 and abs(start.yaw) < 0.01
    b.write(2.5, 2.5)
    last = rig.drive(0.6)
    assert last.pitch > start.pitch + 0.01 and last.pitch_rate > 0.0
    assert last.yaw > start.yaw + 0.005


def test_capabilities_and_status(rig):
    b = rig.backend
    b.open()
    b.read()
    caps = b.capabilities()
    assert isinstance(caps, Capabilities)
    assert caps.u_limit == 2.5 and caps.counts_per_rev == 4096
    assert caps.hardware_watchdog is WATCHDOG[rig.kind]
    assert (caps.watchdog_timeout > 0.0) is WATCHDOG[rig.kind]
    assert caps.supports_disturbances is isinstance(b, DisturbanceInjection) is (rig.kind == 'sim')
    status = b.status()
    missing = set(STATUS_KEYS) - set(status)
    assert not missing
    assert all(isinstance(status[k], (int, float)) for k in STATUS_KEYS)
    assert status['io_errors'] == status['crc_errors'] == status['retries'] == 0
    assert status['reconnects'] == 0 and status['last_latency_s'] >= 0.0


def test_every_backend_keeps_the_protocol_and_only_the_sim_injects_disturbances(rig):
    b = rig.backend
    assert isinstance(b, RigBackend)
    b.open()
    assert b.name == rig.kind
    assert isinstance(b.advance(0.01), int)
    assert isinstance(b.time, float)
    b.set_sensing(SensingParams(velocity_cutoff_hz=10.0))
    if rig.kind == 'sim':
        assert isinstance(b, DisturbanceInjection)
        assert isinstance(float(b.wind_speed), float) and len(b.disturbance) == 2
        assert isinstance(b.wind_enabled, bool)
        b.set_wind_params(WindParams())
        b.set_max_catch_up(0.05)
    else:   # no fake wind, pacing or disturbance fields on a real rig
        assert not isinstance(b, DisturbanceInjection)
        for name in ('pacer', 'wind_speed', 'disturbance', 'set_wind_params', 'add_gust'):
            assert not hasattr(b, name), name
    b.arm()
    assert b.write(0.5, 0.0) == (0.5, 0.0)
    assert isinstance(b.read(), Reading)


@pytest.mark.parametrize('kind', KINDS)
def test_real_rigs_hold_0_v_after_open_until_the_beam_has_rested_at_the_zero(
        kind, tmp_path, monkeypatch, request):
    rig = build(kind, tmp_path, monkeypatch, request, **{'hardware.rest_time': 0.2})
    b = rig.backend
    b.open()
    b.read()
    if kind == 'sim':   # a simulated beam starts at rest, at its exact zero
        assert b.write(1.0, -0.5) == (1.0, -0.5)
        return
    assert b.write(1.0, -0.5) == (0.0, 0.0) and b.armed
    rig.settle()
    assert rig.wait_for_volts((0.0, 0.0), timeout=0.0)
    assert not b.status()['at_rest']
    deadline = time.monotonic() + 2.0
    while not b.status()['at_rest'] and time.monotonic() < deadline:
        assert b.write(1.0, -0.5) == (0.0, 0.0)
        rig.drive(0.01)
    assert b.status()['at_rest'] and b.status()['rest_restarts'] == 0
    assert b.write(1.0, -0.5) == (1.0, -0.5)
    rig.settle()
    assert rig.wait_for_volts((1.0, -0.5))


def test_the_voltage_limit_comes_from_the_driver_parameters(tmp_path, monkeypatch, request):
    for kind in KINDS:
        (tmp_path / kind).mkdir()
        rig = build(kind, tmp_path / kind, monkeypatch, request, u_limit=2.0)
        rig.backend.open()
        assert rig.backend.capabilities().u_limit == 2.0
        assert rig.backend.write(5.0, -5.0) == (2.0, -2.0), kind
        rig.backend.close()
