"""Tests of trms_afc.rig.hardware: what every real-rig backend shares."""

import pytest

from trms_afc.base import jit

# In a fresh process, on a device of nothing but counters (so that no simulation loads
# kernels of its own): the kernels with machine code once the backend is open, and those
# that writes and reads added after that (none: open loaded them).
_PRIMED = """
import time
from trms_afc.base import jit
from trms_afc.rig.hardware import HardwareBackend
from trms_afc.rig.hardware import RawSample

class Counters(HardwareBackend):
    name = 'counters'
    count = 0

    def _connect(self):
        self._set_encoders((2000, 2000), 16)

    def _disconnect(self):
        pass

    def _sample(self):
        self.count += 1
        return RawSample((self.count, 2 * self.count), time.monotonic(), 1e-4)

    def _apply(self, u_main, u_tail):
        pass


backend = Counters()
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
    lines = fresh_python(_PRIMED).splitlines()
    assert lines[0] == '20 True (-2.5, 0.4)'
    # Something to load (else the check below proves nothing), all of it at open.
    assert lines[1] != '[]'
    assert lines[2] == '[]'
