"""
Tests of the reference C firmware (firmware/).

The core is held to the shared protocol vectors and to the Python emulator on fuzzed byte
streams, the host target's plant to trms_afc.physics.plant, and the sanitized host target
on a pty to a fuzzed stream.

The contract suite (handshake, faults, watchdog, unplug, restart) runs against the host
target in test_serial_backend.py.
"""

import ctypes
import os
import random
import subprocess
import sys
import time

import numpy as np
import pytest

from firmware_host import build
from firmware_host import HostFirmware
from firmware_host import LIBRARY
from firmware_host import ROOT
from trms_afc.physics.plant import PRESETS
from trms_afc.physics.plant import rk4_step
from trms_afc.rig import serial_protocol as sp
from trms_afc.rig.emulator import Firmware
from trms_afc.rig.emulator import FirmwareConfig
from trms_afc.rig.emulator import replay
from trms_afc.rig.emulator import vector_config
from trms_afc.rig.hardware import HardwareParams
from trms_afc.rig.serial_backend import SerialBackend
from trms_afc.rig.serial_backend import SerialConfig

VECTORS = os.path.join(ROOT, 'firmware', 'test', 'vectors.txt')
FUZZ_FRAMES = 100_000
STATUS = ('main_mv', 'tail_mv', 'session', 'armed', 'watchdog_latched', 'rx_errors',
          'watchdog_trips')


class Core:
    """The C core in libtrms_fw.so (one instance per process) with a test HAL."""

    def __init__(self, lib):
        self.lib = lib
        self._out = ctypes.create_string_buffer(4096)

    def init(self, config: FirmwareConfig, boot_id: int, boot_us: int = 0) -> None:
        """Start the firmware with ``config`` at ``boot_us``."""
        self.lib.tfw_init(config.version, config.firmware_version, config.counts_per_rev[0],
                          config.counts_per_rev[1], config.watchdog_ms,
                          int(round(config.u_limit * 1000)), boot_id, boot_us)

    def feed(self, data: bytes, t_us: int, counts=(0, 0)) -> bytes:
        """Give it bytes received at ``t_us``; return what it sent."""
        n = self.lib.tfw_feed(data, len(data), t_us % (1 << 32), counts[0], counts[1],
                              self._out, len(self._out))
        assert n >= 0, 'the firmware sent more than 4096 bytes for one chunk'
        return self._out.raw[:n]

    def poll(self, t_us: int) -> None:
        """Run its watchdog check at ``t_us``."""
        self.lib.tfw_poll(t_us % (1 << 32))

    def status(self) -> dict:
        """Return outputs, session, arming and counters."""
        values = (ctypes.c_int32 * 7)()
        self.lib.tfw_status(values)
        return dict(zip(STATUS, values))


@pytest.fixture(scope='session')
def lib():
    """Build and load libtrms_fw.so."""
    build()
    library = ctypes.CDLL(LIBRARY)
    u16, u32, i32, size = ctypes.c_uint16, ctypes.c_uint32, ctypes.c_int32, ctypes.c_size_t
    library.tfw_init.argtypes = [u16, u16, u32, u32, u16, u16, u32, u32]
    library.tfw_feed.argtypes = [ctypes.c_char_p, size, u32, i32, i32, ctypes.c_char_p, size]
    library.tfw_feed.restype = ctypes.c_int
    library.tfw_poll.argtypes = [u32]
    library.tfw_crc16.argtypes = [ctypes.c_char_p, size]
    library.tfw_crc16.restype = u16
    for name in ('tfw_cobs_encode', 'tfw_cobs_decode'):
        getattr(library, name).argtypes = [ctypes.c_char_p, size, ctypes.c_char_p, size]
        getattr(library, name).restype = ctypes.c_int
    library.tfw_model_run.argtypes = [ctypes.POINTER(ctypes.c_double), size, ctypes.c_double,
                                      ctypes.POINTER(ctypes.c_double)]
    return library


@pytest.fixture
def core(lib):
    """Return the C core."""
    return Core(lib)


def python_status(fw: Firmware) -> dict:
    """Return the emulator's Firmware state in Core.status() form."""
    return dict(main_mv=sp.volts_to_mv(fw.u[0]), tail_mv=sp.volts_to_mv(fw.u[1]),
                session=int(fw.session), armed=int(fw.armed),
                watchdog_latched=int(fw.watchdog_latched), rx_errors=fw.rx_errors,
                watchdog_trips=fw.watchdog_trips)


def read_vectors():
    """Yield (title, init fields, steps) from firmware/test/vectors.txt."""
    title, init, steps = None, None, []
    with open(VECTORS) as f:
        for line in f:
            line = line.strip()
            if line.startswith('#') and init is None and line != '#':
                title = line[2:]
            if not line or line.startswith('#'):
                continue
            fields = line.split(' ')
            if fields[0] == 'init':
                if init is not None:
                    yield title, init, steps
                init, steps = [int(v) for v in fields[1:]], []
            else:
                op, t_us, pitch, yaw, data, out = fields[:6]
                expected = dict(zip(STATUS[:4] + STATUS[5:], (int(v) for v in fields[6:])))
                steps.append((op, int(t_us), (int(pitch), int(yaw)),
                              b'' if data == '-' else bytes.fromhex(data),
                              b'' if out == '-' else bytes.fromhex(out), expected))
                title = None
    yield title, init, steps


VECTOR_SETS = list(read_vectors())


def test_the_vectors_file_is_what_its_script_writes():
    done = subprocess.run([sys.executable, os.path.join(ROOT, 'scripts',
                                                        'make_protocol_vectors.py'), '--check'],
                          env=dict(os.environ, PYTHONPATH=ROOT))
    assert done.returncode == 0, (
        'firmware/test/vectors.txt is stale: rerun scripts/make_protocol_vectors.py')


@pytest.mark.parametrize('implementation', ['emulator', 'c_core'])
@pytest.mark.parametrize('index', range(len(VECTOR_SETS)))
def test_both_firmwares_follow_the_shared_vectors(lib, implementation, index):
    _, init, steps = VECTOR_SETS[index]
    assert steps, 'an empty vector set'
    config = vector_config(init)
    if implementation == 'c_core':
        core = Core(lib)
        core.init(config, init[-1])
    else:
        fw = Firmware(config, boot_id=init[-1], now=0.0)
    for i, (op, t_us, counts, data, expected_out, expected) in enumerate(steps):
        out = b''
        if implementation == 'c_core':
            if op == 'rx':
                out = core.feed(data, t_us, counts)
            elif op == 'poll':
                core.poll(t_us)
            else:
                lib.tfw_encoder_fault()
            got = core.status()
        else:
            out = replay(fw, op, t_us, counts, data)
            got = python_status(fw)
        got.pop('watchdog_latched')
        assert (out, got) == (expected_out, expected), f'step {i}: {op} at {t_us} us'


def test_crc_and_cobs_match_the_python_reference(lib):
    assert lib.tfw_crc16(b'123456789', 9) == 0x29B1
    rng = random.Random(3)
    out = ctypes.create_string_buffer(700)
    for n in list(range(0, 300)) + [508, 509, 510]:
        data = bytes(rng.choice((0, 0, rng.randrange(256))) for _ in range(n))
        assert lib.tfw_crc16(data, n) == sp.crc16(data)
        encoded = sp.cobs_encode(data)
        size = lib.tfw_cobs_encode(data, n, out, len(out))
        assert out.raw[:size] == encoded
        size = lib.tfw_cobs_decode(encoded, len(encoded), out, len(out))
        assert out.raw[:size] == data
    assert lib.tfw_cobs_encode(b'\x11' * 10, 10, out, 5) == -1, 'a short buffer is refused'
    assert lib.tfw_cobs_decode(b'\x05\x11\x22', 3, out, len(out)) == -1
    assert lib.tfw_cobs_decode(b'\x05\x11\x22\x33\x44', 5, out, 3) == -1


def test_the_watchdog_is_right_across_the_32_bit_clock_wrap(core):
    boot = (1 << 32) - 50_000
    core.init(FirmwareConfig(), boot_id=1, boot_us=boot)
    core.feed(sp.encode(sp.Hello(), 1), boot + 10_000)
    reply = core.feed(sp.encode(sp.Command(1000, 0, sp.CMD_ARM), 2), boot + 20_000)
    state = sp.decode(reply[1:-1])[1]
    assert state.time_us == 20_000 and core.status()['armed'] == 1
    core.poll(boot + 119_000)                  # after the wrap, 99 ms after the frame
    assert core.status()['main_mv'] == 1000
    core.poll(boot + 121_000)
    assert core.status()['main_mv'] == 0 and core.status()['watchdog_trips'] == 1


def fuzz_stream(rng: random.Random, frames: int, hello_every: int = 40):
    """
    Yield (t_us, counts, bytes) chunks of a fuzzed stream.

    Valid, corrupted, truncated, oversized, replayed and split frames, garbage, and pauses
    long enough for the watchdog.
    """
    sent = []
    t_us = 0
    seq = 0
    for i in range(frames):
        seq = (seq + 1) % sp.SEQ_MODULUS
        kind = rng.random()
        if hello_every and i % hello_every == 0:
            message = sp.Hello(version=1 if rng.random() < 0.9 else rng.randrange(65536))
        else:
            mv = [int(rng.choice((rng.gauss(0, 2000), rng.uniform(-32768, 32767), 2500,
                                  -2501, 32767, -32768))) for _ in range(2)]
            mv = [max(-32768, min(32767, v)) for v in mv]
            message = sp.Command(mv[0], mv[1], rng.randrange(256) if kind < 0.05
                                 else rng.choice((0, sp.CMD_ARM, sp.CMD_ARM, sp.CMD_ARM)))
        wire = sp.encode(message, seq)
        sent.append(wire)
        kind = rng.random()
        if kind < 0.15:     # flip 1-3 bits
            wire = bytearray(wire)
            for _ in range(rng.randint(1, 3)):
                wire[rng.randrange(len(wire))] ^= 1 << rng.randrange(8)
            wire = bytes(wire)
        elif kind < 0.22:   # truncated
            wire = wire[:rng.randrange(len(wire))]
        elif kind < 0.27:   # oversized
            wire = b'\x00' + bytes(rng.randrange(1, 256) for _ in range(rng.randint(65, 400)))
        elif kind < 0.32:   # garbage
            wire = bytes(rng.randrange(256) for _ in range(rng.randint(1, 80)))
        elif kind < 0.40:   # replayed
            wire = rng.choice(sent[-50:])
        pause = rng.random()
        t_us += (rng.randint(90_000, 130_000) if pause < 0.01 else rng.randint(0, 3000))
        counts = (rng.randint(-2 ** 31, 2 ** 31 - 1), rng.randint(-5000, 5000))
        if rng.random() < 0.2 and len(wire) > 2:   # split in two chunks
            cut = rng.randrange(1, len(wire))
            yield t_us, counts, wire[:cut]
            yield t_us, counts, wire[cut:]
        else:
            yield t_us, counts, wire
        if len(sent) > 200:
            del sent[:100]


def test_the_c_core_and_the_emulator_agree_on_a_fuzzed_stream(core):
    """Every answer byte, every output and counter after each chunk, 100 000 frames."""
    config = FirmwareConfig()
    core.init(config, boot_id=77)
    fw = Firmware(config, boot_id=77, now=0.0)
    rng = random.Random(20261215)
    chunks = armed_chunks = tripped = replies = 0
    for t_us, counts, data in fuzz_stream(rng, FUZZ_FRAMES):
        core.poll(t_us)
        fw.tick(t_us * 1e-6)
        out_c = core.feed(data, t_us, counts)
        out_py = b''.join(fw.feed(data, t_us * 1e-6, counts))
        c, py = core.status(), python_status(fw)
        assert out_c == out_py and c == py, f'chunk {chunks}: {data.hex()}'
        assert abs(c['main_mv']) <= 2500 and abs(c['tail_mv']) <= 2500
        assert c['session'] or not c['armed'], 'armed without a session'
        assert c['armed'] or (c['main_mv'], c['tail_mv']) == (0, 0)
        chunks += 1
        armed_chunks += c['armed']
        replies += out_c.count(b'\x00') // 2
        tripped = c['watchdog_trips']
    # The stream must have exercised what it is for.
    assert chunks > FUZZ_FRAMES and armed_chunks > 0.2 * chunks
    assert c['rx_errors'] > 10_000 and tripped > 100 and replies > 0.5 * FUZZ_FRAMES


def test_the_host_plant_is_the_python_plant(lib):
    rng = np.random.default_rng(5)
    steps, dt = 8000, 1e-3
    u = np.repeat(rng.uniform(-2.5, 2.5, size=(steps // 400, 2)), 400, axis=0)
    u[:2000] = (2.5, 2.5)        # drive yaw into its end stop
    x_c = np.zeros((steps, 7))
    lib.tfw_model_run(np.ascontiguousarray(u).ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
                      steps, dt, x_c.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
    p = PRESETS['paper']
    x = (0.0,) * 7
    worst = 0.0
    for i in range(steps):
        x = rk4_step(i * dt, x, tuple(u[i]), (0.0, 0.0), p, dt)
        worst = max(worst, float(np.max(np.abs(np.array(x) - x_c[i]))))
    assert worst < 1e-9, worst
    assert np.max(np.abs(x_c[:, 2])) > p.yaw_stop, 'the stop was reached'


def fuzz_host(em: HostFirmware, rng: random.Random, frames: int, hellos: bool) -> int:
    """
    Write a fuzzed stream to the host firmware's port; return the bytes written.

    Without ``hellos`` the stream holds no HELLO at all (so none to replay either): a
    valid one could only come from a corruption that CRC-16 misses, which for the 1-3 bit
    flips here it never does.
    """
    fd = os.open(os.path.realpath(em.link), os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    written = 0
    try:
        for _, _, data in fuzz_stream(rng, frames, hello_every=40 if hellos else 0):
            while data:
                try:
                    n = os.write(fd, data)
                except BlockingIOError:
                    n = 0
                data = data[n:]
                written += n
                try:
                    while os.read(fd, 65536):
                        pass
                except BlockingIOError:
                    pass
                if not n:
                    time.sleep(1e-4)
    finally:
        os.close(fd)
    return written


def backend_flies(em: HostFirmware) -> None:
    """Require a clean handshake, arming and a command after the fuzzing (rig at rest)."""
    backend = SerialBackend(SerialConfig(port=em.link, timeout=0.05),
                            HardwareParams(retries=3, rest_time=0.0))
    backend.open()
    backend.arm()
    backend.write(1.0, -1.0)
    backend.read()
    assert em.outputs == (1.0, -1.0)
    backend.close()


@pytest.mark.parametrize('hellos', [False, True])
def test_the_sanitized_host_firmware_survives_a_fuzzed_stream(tmp_path, lib, hellos):
    frames = FUZZ_FRAMES // 2
    with HostFirmware(str(tmp_path / 'tty')) as em:
        written = fuzz_host(em, random.Random(7 + hellos), frames, hellos)
        status = em.status()
        # A copy under the host's lock: its reader thread appends while the test reads.
        outputs = [u for _, u in em.output_history()]
        assert written > 10 * frames
        assert all(abs(v) <= 2.5 for u in outputs for v in u)
        if not hellos:
            assert not status['session'] and set(outputs) <= {(0.0, 0.0)}, (
                'no HELLO was valid: nothing may be armed')
        else:
            assert len(set(outputs)) > 100, 'the valid commands were applied'
        assert status['rx_errors'] > frames // 20
        backend_flies(em)
