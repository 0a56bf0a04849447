"""
End-to-end tests of trms_afc.serial_backend against a firmware on a pty: the contract suite.

Each test runs twice: against the Python emulator (``trms_afc.rig.emulator``) and against
the reference C firmware's host target (``firmware/``, built with AddressSanitizer and
UBSan; ``firmware_host``). Both sit behind the same interface and must pass the same tests.

Every fault ends in the documented safe state (docs/hardware.md, "Faults"): a transient one
costs retries and is counted; a persistent one raises ``BackendError`` after ``retries``
resends, and ``safe_stop`` then puts 0 V out; a lost port or firmware session disarms the
backend (0 V until ``arm()``); a host that stops talking is stopped by the firmware watchdog.
"""

import gc
import os
import time

import pytest

from firmware_host import build
from firmware_host import HostFirmware
from trms_afc.rig.contract import BackendError
from trms_afc.rig.emulator import Emulator
from trms_afc.rig.emulator import FirmwareConfig
from trms_afc.rig.hardware import HardwareParams
from trms_afc.rig.serial_backend import SerialBackend
from trms_afc.rig.serial_backend import SerialConfig

TIMEOUT = 0.05     # [s] per COMMAND: generous for a loaded machine
RETRIES = 3


def backend_for(link: str, retries: int = RETRIES, rest_time: float = 0.0,
                **config) -> SerialBackend:
    """
    Return a (closed) backend on ``link`` with this file's timing.

    Without the wait for the beam at rest (``rest_time`` 0) unless asked: these tests are
    about the link, and their rig is at rest.
    """
    base = dict(port=link, timeout=TIMEOUT, handshake_timeout=0.2, reconnect_interval=0.1)
    base.update(config)
    return SerialBackend(SerialConfig(**base), HardwareParams(retries=retries,
                                                              stale_latency=0.02,
                                                              rest_time=rest_time))


@pytest.fixture(scope='session')
def host_firmware_built():
    """Build the host target once a session."""
    build()


@pytest.fixture(params=['emulator', 'host_firmware'])
def device(request, tmp_path):
    """Return a factory of the firmware under test: ``(name, config)`` -> not started."""
    if request.param == 'host_firmware':
        request.getfixturevalue('host_firmware_built')
        return lambda name='ttyTRMS', config=None: HostFirmware(str(tmp_path / name), config)
    return lambda name='ttyTRMS', config=None: Emulator(str(tmp_path / name), config)


@pytest.fixture
def emulator(device):
    # The firmware's 100 ms watchdog trips on any longer pause of this process between two
    # frames, as it must. A full garbage collection late in a long test session can be such
    # a pause (not what these tests are about): collect now, and not during the test.
    gc.collect()
    gc.disable()
    try:
        with device() as em:
            yield em
    finally:
        gc.enable()


@pytest.fixture
def link(emulator):
    """Yield an open backend holding 1 V on the main motor, and the emulator."""
    backend = backend_for(emulator.link)
    backend.open()
    backend.write(1.0, 0.0)
    backend.read()
    assert emulator.outputs == (1.0, 0.0)
    yield backend, emulator
    backend.close()


def wait_until(predicate, timeout: float = 0.5) -> float:
    """Poll ``predicate`` until true; return the time it took (fail after ``timeout``)."""
    start = time.monotonic()
    while not predicate():
        assert time.monotonic() - start < timeout, 'condition not reached in time'
        time.sleep(5e-4)
    return time.monotonic() - start


def timed_failure(backend) -> tuple:
    """Return ``(seconds, message)`` of a read that must raise BackendError."""
    start = time.monotonic()
    with pytest.raises(BackendError) as err:
        backend.read()
    return time.monotonic() - start, str(err.value)


# Lost requests hold back the firmware watchdog: 1 x TIMEOUT stays well below its 100 ms.
@pytest.mark.parametrize('kind, lost', [('crc', 2), ('truncate', 2), ('drop', 2),
                                        ('rx_noise', 1)])
def test_a_lost_answer_is_resent_within_the_budget(link, kind, lost):
    backend, em = link
    em.inject(kind, lost)
    reading = backend.read()
    s = backend.status()
    assert s['retries'] == lost and s['timeouts'] == lost and s['io_errors'] == lost, s
    if kind in ('crc', 'truncate'):
        assert s['crc_errors'] + s['framing_errors'] == lost
    if kind == 'rx_noise':
        assert s['device_rx_errors'] == lost
    assert not reading.stale and em.outputs == (1.0, 0.0), 'the motors never noticed'


def test_garbage_between_frames_costs_no_retry(link):
    backend, em = link
    em.inject('garbage', 3)
    for _ in range(3):
        backend.read()
    s = backend.status()
    assert s['retries'] == 0 and s['crc_errors'] + s['framing_errors'] >= 3
    assert em.outputs == (1.0, 0.0)


def test_persistent_crc_errors_raise_after_the_retries_then_safe_stop_gives_0_v(link):
    backend, em = link
    em.inject('crc', 100)
    seconds, message = timed_failure(backend)
    assert f'failed {RETRIES + 1} times' in message
    assert (RETRIES + 1) * TIMEOUT * 0.9 < seconds < (RETRIES + 1) * TIMEOUT + 0.3, seconds
    assert backend.status()['retries'] == RETRIES
    assert em.outputs == (1.0, 0.0), 'the firmware still gets valid commands'
    backend.safe_stop()
    assert wait_until(lambda: em.outputs == (0.0, 0.0)) < 0.1
    em.inject('crc', -em.pending('crc'))
    assert backend.read() and backend.armed, 'a transient fault does not disarm'


def test_a_silent_host_is_stopped_by_the_firmware_watchdog(link):
    backend, em = link
    backend.write(2.0, 1.0)
    backend.read()
    assert em.outputs == (2.0, 1.0)
    time.sleep(0.25)   # the host hangs: no frames
    assert em.outputs == (0.0, 0.0)
    assert 0.100 <= em.zeroed_at() - em.last_valid_rx < 0.150, 'about 100 ms'
    seconds, message = timed_failure(backend)
    assert 'watchdog tripped' in message and 'disarmed' in message and seconds < 0.1
    assert not backend.armed and backend.status()['session_losses'] == 1
    backend.read()   # a new handshake; the motors stay at 0 V
    assert backend.status()['reconnects'] == 1
    assert backend.write(2.0, 1.0) == (0.0, 0.0)
    backend.read()
    assert em.outputs == (0.0, 0.0)
    backend.arm()
    backend.write(0.5, 0.0)
    backend.read()
    assert em.outputs == (0.5, 0.0)


def test_unplug_raises_at_once_and_replug_never_rearms_by_itself(link):
    backend, em = link
    backend.write(1.5, 0.0)
    backend.read()
    em.unplug()
    assert em.outputs == (0.0, 0.0), 'an unpowered bridge drives nothing'
    seconds, message = timed_failure(backend)
    assert 'lost' in message and 'disarmed' in message and seconds < 0.1
    assert not backend.armed
    seconds, message = timed_failure(backend)
    assert 'down; next reconnect attempt' in message and seconds < 0.05
    em.replug()
    time.sleep(0.12)   # reconnect_interval
    first = backend.read()
    assert backend.status()['reconnects'] == 1
    assert (first.pitch, first.yaw) == (0.0, 0.0), 'a rebooted firmware: zero again'
    assert backend.write(1.5, 0.0) == (0.0, 0.0)
    for _ in range(20):
        backend.read()
        assert em.outputs == (0.0, 0.0)
    backend.arm()
    assert backend.write(1.5, 0.0) == (1.5, 0.0)
    backend.read()
    assert em.outputs == (1.5, 0.0)


def test_unplugged_for_good_keeps_failing_and_arm_refuses(link):
    backend, em = link
    em.unplug()
    timed_failure(backend)
    time.sleep(0.12)
    seconds, message = timed_failure(backend)
    assert 'cannot be opened' in message and seconds < 0.1
    with pytest.raises(BackendError):
        backend.arm()
    backend.safe_stop()
    backend.close()
    assert not backend.is_open


def test_a_firmware_restart_disarms(link):
    backend, em = link
    em.restart_firmware()
    _, message = timed_failure(backend)
    assert 'restarted' in message
    backend.read()
    assert not backend.armed and em.outputs == (0.0, 0.0)
    assert backend.status()['reconnects'] == 1


def test_a_slow_device_gives_stale_samples_then_a_fault(emulator):
    em = emulator
    backend = backend_for(em.link, retries=1, timeout=0.2)
    backend.open()
    backend.write(1.0, 0.0)
    em.delay = 0.05    # above stale_latency (0.02 s), below the timeout (0.2 s)
    reading = backend.read()
    s = backend.status()
    assert reading.stale and s['last_latency_s'] >= 0.05 and s['retries'] == 0, s
    assert em.outputs == (1.0, 0.0)
    em.delay = 0.6     # above the timeout
    seconds, message = timed_failure(backend)
    assert 'failed 2 times' in message and 0.38 < seconds < 1.0, (seconds, message)
    backend.safe_stop()
    assert wait_until(lambda: em.outputs == (0.0, 0.0)) < 0.1, 'applied before answering'
    em.delay = 0.0
    deadline = time.monotonic() + 2.0
    while True:        # the driver keeps reading (in FAULT) while the late answers drain
        try:
            reading = backend.read()
            break
        except BackendError:
            assert time.monotonic() < deadline
    assert not reading.stale and backend.status()['unmatched_replies'] >= 2
    backend.close()


def test_an_encoder_fault_flag_makes_the_sample_implausible(link):
    backend, em = link
    em.flag_encoder_fault()
    assert backend.read().implausible
    assert not backend.read().implausible
    assert backend.status()['implausible_readings'] == 1


def test_close_waits_for_0_v_and_disarms_the_firmware(link):
    backend, em = link
    backend.write(2.0, 2.0)
    backend.read()
    backend.close()
    assert em.outputs == (0.0, 0.0) and not em.armed


def test_readings_follow_the_rig(link):
    backend, em = link
    backend.write(2.5, 2.0)
    for _ in range(200):
        reading = backend.read()
        time.sleep(2e-3)
    truth = em.truth()
    assert truth.pitch > 0.02
    assert abs(reading.pitch - truth.pitch) < 0.01 and abs(reading.yaw - truth.yaw) < 0.01
    assert abs(reading.pitch_rate - truth.pitch_rate) < 0.3 * abs(truth.pitch_rate) + 0.05


def exchange(backend, seconds: float, volts=(1.0, 0.0)):
    """Write ``volts`` and read every 2 ms for ``seconds``; yield after each exchange."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        backend.write(*volts)
        yield backend.read()
        time.sleep(2e-3)


def test_a_swinging_beam_holds_the_motors_at_0_v_until_it_rests_and_is_zeroed_there(tmp_path):
    # The emulator's beam only: the host firmware's cannot be moved by hand.
    gc.collect()
    with Emulator(str(tmp_path / 'ttyTRMS')) as em:
        em.move_beam(0.3)            # let go 0.3 rad up: it swings
        backend = backend_for(em.link, rest_time=0.3)
        backend.open()
        try:
            for _ in exchange(backend, 1.0):
                assert em.outputs == (0.0, 0.0)
            status = backend.status()
            assert not status['at_rest'] and status['rest_restarts'] > 0 and status['armed']
            em.move_beam(0.0)        # caught, and held at the rest pose
            for _ in exchange(backend, 1.0):
                if em.outputs == (1.0, 0.0):
                    break
            assert backend.status()['at_rest'] and em.outputs == (1.0, 0.0)
            for reading in exchange(backend, 0.5, (2.5, 0.0)):
                pass
            # Zeroed at the rest pose, not where the swing was when the backend opened.
            truth = em.truth()
            assert truth.pitch > 0.02 and abs(reading.pitch - truth.pitch) < 0.01
        finally:
            backend.close()


def test_the_firmware_s_own_voltage_limit_wins(device):
    with device('tty', FirmwareConfig(u_limit=2.0)) as em:
        backend = backend_for(em.link)
        backend.open()
        assert backend.capabilities().u_limit == 2.0
        assert backend.write(5.0, -5.0) == (2.0, -2.0)
        backend.close()


@pytest.mark.parametrize('config, reason', [
    (FirmwareConfig(version=2), 'protocol version 2'),
    (FirmwareConfig(watchdog_ms=500), 'watchdog of 500 ms'),
])
def test_open_refuses_a_firmware_that_breaks_the_protocol(device, config, reason):
    with device('tty', config) as em:
        backend = backend_for(em.link)
        with pytest.raises(BackendError, match=reason):
            backend.open()
        assert not backend.is_open and em.outputs == (0.0, 0.0)


def test_open_names_a_missing_port_and_a_silent_device(tmp_path):
    missing = str(tmp_path / 'nothing')
    with pytest.raises(BackendError, match=f'serial port {missing} cannot be opened'):
        backend_for(missing).open()
    master, slave = os.openpty()   # a port with nothing behind it
    try:
        start = time.monotonic()
        with pytest.raises(BackendError, match='no answer to HELLO'):
            backend_for(os.ttyname(slave), handshake_timeout=0.05).open()
        assert time.monotonic() - start < (RETRIES + 1) * 0.05 + 0.1
    finally:
        os.close(master)
        os.close(slave)
