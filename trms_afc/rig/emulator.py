"""
A TRMS microcontroller bridge in software: the firmware logic and the simulated rig on a pty.

``Firmware`` is the reference firmware behaviour of ``docs/hardware.md`` without any I/O:
sessions (HELLO), arming, clamping, the watchdog (armed and no valid frame for
``watchdog_ms``: 0 V and the session ends) and the replies. ``Emulator`` runs it in a
thread behind a pseudo-terminal (``os.openpty``) reached through a stable symlink (like a udev
``/dev/serial/by-id`` name), with the simulated plant (``backends.SimBackend``, ideal
sensing) as the rig and quadrature counts of its true angles as the encoders. It injects
faults on demand: corrupted CRCs, truncated frames, garbage, lost replies, noise on the
received frames, an encoder glitch, a slow device, a firmware restart, unplug and replug.

Run ``python -m trms_afc.rig.emulator --link /tmp/ttyTRMS`` and start the driver with
``backend:=serial serial.port:=/tmp/ttyTRMS`` to fly the simulated rig over the protocol.
"""

import argparse
from collections import deque
from dataclasses import dataclass
import math
import os
import random
import select
import sys
import threading
import time
import tty
from typing import List
from typing import Optional
from typing import Tuple

from trms_afc.rig import serial_protocol as sp
from trms_afc.rig.sim_backend import SimBackend
from trms_afc.physics.plant import PlantParams
from trms_afc.physics.plant import saturate
from trms_afc.physics.plant import U_LIMIT
from trms_afc.physics.sensing import quantise
from trms_afc.physics.sensing import SensingParams

LOOP_PERIOD = 5e-4   # [s] longest wait of the emulator loop for received bytes
FAULT_KINDS = ('crc', 'truncate', 'drop', 'garbage', 'rx_noise')


@dataclass(frozen=True)
class FirmwareConfig:
    """What a firmware build knows about itself and its rig."""

    version: int = sp.PROTOCOL_VERSION
    firmware_version: int = 0x0100
    counts_per_rev: Tuple[int, int] = (4096, 4096)
    watchdog_ms: int = 100
    u_limit: float = U_LIMIT


class Firmware:
    """The firmware's protocol logic: feed it frames and time, it answers and sets outputs."""

    def __init__(self, config: FirmwareConfig = None, boot_id: int = 1, now: float = 0.0):
        self.config = config or FirmwareConfig()
        self.boot_id = boot_id
        self.boot_time = now
        self.session = False
        self.watchdog_latched = False
        self.armed = False
        self.u = (0.0, 0.0)
        self.last_valid = now
        self.rx_errors = 0
        self.watchdog_trips = 0
        self.tx_seq = 0
        self.clamped = False
        self.encoder_fault = False
        self._splitter = sp.FrameSplitter()

    def feed(self, data: bytes, now: float, counts: Tuple[int, int]) -> List[bytes]:
        """
        Take received bytes (any split, delimiters included); return the wire replies.

        A frame overflowing ``MAX_ENCODED`` is a bad frame, counted in ``rx_errors`` when
        its delimiter arrives (as the C core, firmware/core/trms_fw.c, counts it).
        """
        replies = []
        for piece in sp.split_after_delimiters(data):
            dropped = self._splitter.dropped
            frames = self._splitter.feed(piece)
            self.rx_errors = (self.rx_errors + self._splitter.dropped - dropped) % sp.SEQ_MODULUS
            for frame in frames:
                reply = self.receive(frame, now, counts)
                if reply is not None:
                    replies.append(sp.encode(reply[1], reply[0]))
        return replies

    def receive(self, encoded: bytes, now: float, counts: Tuple[int, int]):
        """Handle one received COBS frame; return ``(seq, reply)`` or None (no answer)."""
        try:
            seq, msg = sp.decode(encoded)
        except sp.FrameError:
            self.rx_errors = (self.rx_errors + 1) % sp.SEQ_MODULUS
            return None
        if isinstance(msg, sp.Hello):
            self.last_valid = now
            self._stop()
            self.session = msg.version == self.config.version
            self.watchdog_latched = False
            return self._reply(self._hello_ack(seq))
        if isinstance(msg, sp.Command):
            self.last_valid = now
            if self.session:
                self._command(msg)
            return self._reply(self._state(seq, now, counts))
        self.rx_errors = (self.rx_errors + 1) % sp.SEQ_MODULUS
        return None

    def tick(self, now: float) -> None:
        """Run the watchdog: armed and no valid frame for ``watchdog_ms`` -> 0 V, no session."""
        if (self.session and self.armed
                and now - self.last_valid > self.config.watchdog_ms * 1e-3):
            self._stop()
            self.session = False
            self.watchdog_latched = True
            self.watchdog_trips = (self.watchdog_trips + 1) % sp.SEQ_MODULUS

    def _stop(self) -> None:
        self.u = (0.0, 0.0)
        self.armed = False

    def _command(self, msg: sp.Command) -> None:
        self.armed = bool(msg.flags & sp.CMD_ARM)
        if not self.armed:
            self.u = (0.0, 0.0)
            return
        lim = self.config.u_limit
        wanted = (msg.u_main_mv * 1e-3, msg.u_tail_mv * 1e-3)
        self.u = (saturate(wanted[0], lim), saturate(wanted[1], lim))
        self.clamped = self.clamped or self.u != wanted

    def _reply(self, msg):
        self.tx_seq = sp.next_seq(self.tx_seq)
        return self.tx_seq, msg

    def _hello_ack(self, seq: int) -> sp.HelloAck:
        c = self.config
        return sp.HelloAck(seq, c.version, c.firmware_version, self.boot_id,
                           c.counts_per_rev[0], c.counts_per_rev[1], c.watchdog_ms,
                           int(round(c.u_limit * 1000)))

    def _state(self, seq: int, now: float, counts: Tuple[int, int]) -> sp.State:
        flags = ((sp.ST_ARMED if self.armed else 0)
                 | (sp.ST_WATCHDOG if self.watchdog_latched else 0)
                 | (0 if self.session else sp.ST_NO_SESSION)
                 | (sp.ST_ENCODER_FAULT if self.encoder_fault else 0)
                 | (sp.ST_CLAMPED if self.clamped else 0))
        self.encoder_fault = False
        self.clamped = False
        time_us = int(round((now - self.boot_time) * 1e6)) % (1 << 32)
        return sp.State(seq, time_us, counts[0], counts[1], sp.volts_to_mv(self.u[0]),
                        sp.volts_to_mv(self.u[1]), flags, self.rx_errors, self.watchdog_trips)


def vector_config(init) -> FirmwareConfig:
    """Return the configuration of an ``init`` line of firmware/test/vectors.txt."""
    version, firmware_version, cpr_pitch, cpr_yaw, watchdog_ms, u_limit_mv, _ = init
    return FirmwareConfig(version=version, firmware_version=firmware_version,
                          counts_per_rev=(cpr_pitch, cpr_yaw), watchdog_ms=watchdog_ms,
                          u_limit=u_limit_mv / 1000.0)


def replay(fw: Firmware, op: str, t_us: int, counts: Tuple[int, int], data: bytes) -> bytes:
    """Apply one step of firmware/test/vectors.txt to ``fw``; return what it sent."""
    if op == 'rx':
        return b''.join(fw.feed(data, t_us * 1e-6, counts))
    if op == 'poll':
        fw.tick(t_us * 1e-6)
    elif op == 'encoder_fault':
        fw.encoder_fault = True
    else:
        raise ValueError(f'unknown vector step {op!r}')
    return b''


def last_zeroing(history) -> Optional[float]:
    """Return the time of the last change to 0 V in ``history`` ((time, (u, u)) pairs)."""
    for i in range(len(history) - 1, 0, -1):
        if history[i][1] == (0.0, 0.0) and history[i - 1][1] != (0.0, 0.0):
            return history[i][0]
    return None


def corrupt_crc(wire: bytes) -> bytes:
    """Return an encoded frame with one CRC bit flipped (the frame still decodes as COBS)."""
    raw = bytearray(sp.cobs_decode(wire.strip(sp.DELIMITER)))
    raw[-1] ^= 0x01
    return sp.DELIMITER + sp.cobs_encode(bytes(raw)) + sp.DELIMITER


class Emulator:
    """``Firmware`` + simulated rig behind a pty at ``link``, in a background thread."""

    def __init__(self, link: str, config: FirmwareConfig = None, plant_params: PlantParams = None,
                 seed: int = 0):
        self.link = link
        self.config = config or FirmwareConfig()
        self.rig = SimBackend(plant_params, sensing_params=SensingParams(ideal=True), seed=seed)
        self.rig.open()
        self.delay = 0.0                 # [s] every reply is sent this late (a slow device)
        self.count_offset = (0, 0)       # added to the counts (an encoder glitch)
        self.angle_jitter = SensingParams().noise_std   # [rad] RMS on the counted angles
        self.history = deque(maxlen=4096)  # (monotonic time, (u_main, u_tail)) at changes
        self.last_valid_rx = None        # monotonic time of the last frame the firmware took
        self._random = random.Random(seed)
        self._faults = dict.fromkeys(FAULT_KINDS, 0)
        self._lock = threading.RLock()
        self._boots = 0
        self._fds = None
        self._outbox = []
        self._running = False
        self._thread = None
        self.firmware = None
        self._last_step = time.monotonic()

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> 'Emulator':
        """Power up and plug in; start the thread."""
        self._plug()
        self._running = True
        self._thread = threading.Thread(target=self._run, name='trms-emulator', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and unplug."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            self._unplug()

    def __enter__(self) -> 'Emulator':
        """Start."""
        return self.start()

    def __exit__(self, *exc) -> None:
        """Stop."""
        self.stop()

    # -- faults -------------------------------------------------------------------------

    def inject(self, kind: str, count: int = 1) -> None:
        """Apply fault ``kind`` (one of FAULT_KINDS) to the next ``count`` frames."""
        if kind not in FAULT_KINDS:
            raise ValueError(f'fault {kind!r} unknown; choose one of {FAULT_KINDS}')
        with self._lock:
            self._faults[kind] += count

    def pending(self, kind: str) -> int:
        """Return how many ``kind`` faults are still to be applied."""
        with self._lock:
            return self._faults[kind]

    def unplug(self) -> None:
        """Pull the cable: the port vanishes, the firmware loses power (0 V)."""
        with self._lock:
            self._unplug()

    def replug(self) -> None:
        """Plug back in: a new pty behind the same link, the firmware boots afresh."""
        with self._lock:
            self._unplug()
            self._plug()

    def restart_firmware(self) -> None:
        """Reset the microcontroller (brown-out, reset button) without losing the port."""
        with self._lock:
            self._boot()

    def move_beam(self, pitch: float, yaw: float = 0.0) -> None:
        """Put the beam at ``pitch`` / ``yaw`` [rad], at rest there (a hand moves it)."""
        with self._lock:
            x = list(self.rig.plant.x)
            x[0], x[1], x[2], x[3] = pitch, 0.0, yaw, 0.0
            self.rig.plant.x = x

    def flag_encoder_fault(self) -> None:
        """Make the next STATE report an illegal quadrature transition."""
        with self._lock:
            if self.firmware is not None:
                self.firmware.encoder_fault = True

    @property
    def plugged(self) -> bool:
        """Tell whether the port exists."""
        return self._fds is not None

    @property
    def armed(self) -> bool:
        """Tell whether the firmware follows commands now."""
        with self._lock:
            return self.firmware is not None and self.firmware.armed

    @property
    def outputs(self) -> Tuple[float, float]:
        """Return the voltages on the motors now [V]."""
        with self._lock:
            return self.firmware.u if self.firmware is not None else (0.0, 0.0)

    def truth(self):
        """Return the rig's true angles and rates (``backends.Reading``)."""
        with self._lock:
            return self.rig.truth()

    def zeroed_at(self) -> Optional[float]:
        """Return when the outputs last went from nonzero to 0 V (monotonic), or None."""
        with self._lock:
            return last_zeroing(list(self.history))

    # -- internals ----------------------------------------------------------------------

    def _boot(self) -> None:
        self._boots += 1
        now = time.monotonic()
        self.firmware = Firmware(self.config, boot_id=0x5EED0000 + self._boots, now=now)
        self._outbox = []
        self._record(now)

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = f'{self.link}.tmp{os.getpid()}'
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link)
        self._fds = (master, slave)
        self._boot()

    def _unplug(self) -> None:
        if self._fds is None:
            return
        for fd in self._fds:
            os.close(fd)
        self._fds = None
        if os.path.lexists(self.link):
            os.unlink(self.link)
        self.firmware = None
        self._outbox = []
        self._record(time.monotonic())

    def _record(self, now: float) -> None:
        u = self.firmware.u if self.firmware is not None else (0.0, 0.0)
        if not self.history or self.history[-1][1] != u:
            self.history.append((now, u))
        self.rig.write(*u)

    def _counts(self) -> Tuple[int, int]:
        # The beam jitters (rotor vibration) as in the sensing model: without it a perfect
        # hover holds one count, and the driver's frozen-encoder rule would rightly trip.
        x = self.rig.truth()
        cpr = self.config.counts_per_rev
        res = (2.0 * math.pi / cpr[0], 2.0 * math.pi / cpr[1])
        jitter = (self._random.gauss(0.0, self.angle_jitter),
                  self._random.gauss(0.0, self.angle_jitter))
        return (round(quantise(x.pitch + jitter[0], res[0]) / res[0]) + self.count_offset[0],
                round(quantise(x.yaw + jitter[1], res[1]) / res[1]) + self.count_offset[1])

    def _take(self, kind: str) -> bool:
        if self._faults[kind] > 0:
            self._faults[kind] -= 1
            return True
        return False

    def _run(self) -> None:
        while self._running:
            fds = self._fds
            ready = []
            if fds is not None:
                try:
                    ready, _, _ = select.select([fds[0]], [], [], LOOP_PERIOD)
                except (OSError, ValueError):
                    ready = []
            else:
                time.sleep(LOOP_PERIOD)
            with self._lock:
                self._step(ready)

    def _step(self, ready) -> None:
        now = time.monotonic()
        self.rig.advance(now - self._last_step)
        self._last_step = now
        if self._fds is None:
            return
        if ready:
            try:
                data = os.read(self._fds[0], 4096)
            except (BlockingIOError, OSError):
                data = b''
            if data:
                self._handle(data, now)
        self.firmware.tick(now)
        self._record(now)
        self._send_due(now)

    def _handle(self, data: bytes, now: float) -> None:
        if self._take('rx_noise'):
            data = bytes(((b ^ 0x5A) or 0x01) if b else 0 for b in data)
        valid = self.firmware.last_valid
        replies = self.firmware.feed(data, now, self._counts())
        if self.firmware.last_valid != valid:
            self.last_valid_rx = self.firmware.last_valid
        self._record(now)
        self._outbox.extend((now + self.delay, wire) for wire in replies)

    def _send_due(self, now: float) -> None:
        while self._outbox and self._outbox[0][0] <= now:
            wire = self._outbox.pop(0)[1]
            if self._take('drop'):
                continue
            if self._take('crc'):
                wire = corrupt_crc(wire)
            if self._take('truncate'):
                wire = wire[:len(wire) // 2]
            if self._take('garbage'):
                wire = bytes(self._random.randrange(256) for _ in range(24)) + wire
            try:
                os.write(self._fds[0], wire)
            except (BlockingIOError, OSError):
                pass


def main(argv=None) -> int:
    """Run the emulator until Ctrl-C."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--link', default='/tmp/ttyTRMS', help='symlink to the pty')
    parser.add_argument('--watchdog-ms', type=int, default=100)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    emulator = Emulator(args.link, FirmwareConfig(watchdog_ms=args.watchdog_ms), seed=args.seed)
    with emulator:
        print(f'TRMS firmware emulator on {args.link} -> {os.readlink(args.link)}; Ctrl-C stops',
              flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == '__main__':
    sys.exit(main())
