"""Tests of trms_afc.rig.hardware: what every real-rig backend shares."""

import math
from pathlib import Path
import time

import pytest

from trms_afc.base import jit
from trms_afc.rig.hardware import HardwareBackend
from trms_afc.rig.hardware import HardwareParams
from trms_afc.rig.hardware import RawSample

# In a fresh process, on the scripted device below with counts that only grow (so that no
# simulation loads kernels of its own): the kernels with machine code once the backend is
# open, and those that writes and reads added after that (none: open loaded them).
_PRIMED = """
import itertools
import sys
import time
sys.path.insert(0, {test_dir!r})
from test_hardware import Scripted
from trms_afc.base import jit

backend = Scripted((k, 2 * k) for k in itertools.count(1))
before_open = jit.loaded()
backend.open()
after_open = jit.loaded()
for k in range(20):
    backend.write((-1) ** k * 9.0, 0.4)
    reading = backend.read()
    time.sleep(0.002)
print(reading.seq, reading.pitch_rate > 0.0, backend.u)
print(jit.gained(before_open, after_open))
print(jit.gained(after_open))
"""


@pytest.mark.skipif(not jit.ENABLED, reason='TRMS_JIT=0: nothing is loaded')
def test_open_loads_every_kernel_a_read_or_write_reaches(fresh_python):
    # Loaded (or, on the first run after a change, compiled) in the driver's first ticks,
    # they would stall its loop (SimBackend.prime; HardwareBackend._prime).
    lines = fresh_python(_PRIMED.format(test_dir=str(Path(__file__).parent))).splitlines()
    assert lines[0] == '20 True (-2.5, 0.4)'
    # Something to load (else the check below proves nothing), all of it at open.
    assert lines[1] != '[]'
    assert lines[2] == '[]'


class Scripted(HardwareBackend):
    """A device replaying pitch/yaw counts (2000 per revolution), 10 ms apart on its clock."""

    name = 'scripted'

    def __init__(self, counts, **kwargs):
        super().__init__(**kwargs)
        self.counts = iter(counts)
        self.clock = 0.0
        self.applied = []

    def _connect(self):
        self._set_encoders((2000, 2000), 16)

    def _disconnect(self):
        pass

    def _sample(self):
        self.clock += 0.01
        return RawSample(next(self.counts), time.monotonic(), 1e-4, device_time=self.clock)

    def _apply(self, u_main, u_tail):
        self.applied.append((u_main, u_tail))


def swing_then_rest(swing_samples: int, rest_samples: int, amplitude: float = 0.3):
    """Return the counts of a beam swinging (0.7 Hz) about its rest pose, then held there."""
    per_rad = 2000 / (2.0 * math.pi)
    swing = [(round(amplitude * math.cos(2.0 * math.pi * 0.7 * 0.01 * k) * per_rad), 7)
             for k in range(swing_samples)]
    return swing + [(0, 7)] * rest_samples


def fly(backend, samples: int):
    """Command 1 V / 0.5 V and read ``samples`` times; return what each write gave."""
    outputs = []
    for _ in range(samples):
        outputs.append(backend.write(1.0, 0.5))
        backend.read()
    return outputs


def test_the_motors_wait_at_0_v_until_the_beam_has_rested_at_the_zero():
    backend = Scripted(swing_then_rest(200, 100), hardware=HardwareParams(rest_time=0.5))
    backend.open()
    outputs = fly(backend, 300)
    # Swinging (2 s), then 0.5 s of rest on the device clock: 0 V all along, whatever is asked.
    assert set(outputs[:250]) == {(0.0, 0.0)}
    assert outputs[252:] == [(1.0, 0.5)] * 48
    status = backend.status()
    assert status['at_rest'] and status['armed']
    assert status['rest_restarts'] > 10


def test_a_zero_taken_mid_swing_is_taken_again_at_the_rest_pose():
    backend = Scripted(swing_then_rest(200, 60) + [(0, 7)], hardware=HardwareParams())
    backend.open()
    fly(backend, 260)
    reading = backend.read()
    # The first sample (0.3 rad) was the zero; the rest pose is 0 counts, read as 0 rad.
    assert reading.pitch == 0.0 and reading.yaw == 0.0
    # Each new zero restarts the rate filter: no rate from the jump back to 0.
    assert reading.pitch_rate == 0.0


def test_moves_within_the_tolerance_keep_the_zero_and_rest_time_0_trusts_the_first_sample():
    wobble = [(k % 3, 0) for k in range(60)]   # +/- 2 counts: 6 mrad, inside 10 mrad
    backend = Scripted(wobble, hardware=HardwareParams(rest_time=0.3))
    backend.open()
    outputs = fly(backend, 60)
    assert outputs[:29] == [(0.0, 0.0)] * 29 and outputs[-1] == (1.0, 0.5)
    assert backend.status()['rest_restarts'] == 0
    trusting = Scripted(swing_then_rest(5, 0), hardware=HardwareParams(rest_time=0.0))
    trusting.open()
    assert fly(trusting, 5) == [(1.0, 0.5)] * 5
    assert trusting.status()['at_rest']


def test_the_rest_check_starts_again_at_each_zeroing():
    backend = Scripted([(0, 0)] * 200, hardware=HardwareParams(rest_time=0.2))
    backend.open()
    assert fly(backend, 25)[-1] == (1.0, 0.5)
    backend._set_encoders((2000, 2000), 16)    # what a firmware restart does
    assert backend.output == (0.0, 0.0) and not backend.status()['at_rest']
    outputs = fly(backend, 25)
    assert outputs[0] == (0.0, 0.0) and outputs[-1] == (1.0, 0.5)
