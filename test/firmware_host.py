"""
The reference firmware's host target behind the interface of the Python emulator.

``HostFirmware`` runs firmware/build/trms_fw_host_asan with the interface of
``trms_afc.rig.emulator.Emulator``, so the same contract tests run on both. The firmware
runs in its own process, built with AddressSanitizer and UBSan; it is steered through its
stdin and reports events on its stdout (firmware/host/trms_fw_host.c). Times in
its events are CLOCK_MONOTONIC, the clock of Python's ``time.monotonic`` on Linux.
"""

from collections import deque
import os
import queue
import subprocess
import threading
import time
from typing import Optional
from typing import Tuple

from trms_afc.rig.emulator import last_zeroing
from trms_afc.rig.emulator import FirmwareConfig
from trms_afc.rig.contract import Reading

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIRMWARE = os.path.join(ROOT, 'firmware')
HOST_ASAN = os.path.join(FIRMWARE, 'build', 'trms_fw_host_asan')
LIBRARY = os.path.join(FIRMWARE, 'build', 'libtrms_fw.so')
REPLY_TIMEOUT = 5.0   # [s] for an answer on stdin/stdout (sanitizers are slow to start)


def build() -> None:
    """Build the sanitized host target and the test library (make: only what changed)."""
    done = subprocess.run(['make', '-s', '-C', FIRMWARE, 'sanitize', 'lib'],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f'make -C firmware failed:\n{done.stdout}{done.stderr}')


class HostFirmware:
    """The host firmware process at ``link``: the Emulator's interface, and its exit code."""

    def __init__(self, link: str, config: FirmwareConfig = None, binary: str = HOST_ASAN):
        self.link = link
        self.config = config or FirmwareConfig()
        self.binary = binary
        self.history = deque(maxlen=4096)   # (monotonic time, (u_main, u_tail)) at changes
        self.boots = []                     # (boot_id, monotonic time)
        self.valid_frames = 0
        self.output_changes = 0
        self.last_valid_rx = None
        self.stderr = ''
        self._answers = queue.Queue()
        self._process = None
        self._reader = None
        self._delay = 0.0
        self._lock = threading.Lock()

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> 'HostFirmware':
        """Start the process and wait until its port exists."""
        c = self.config
        args = [self.binary, '--link', self.link, '--watchdog-ms', str(c.watchdog_ms),
                '--u-limit-mv', str(int(round(c.u_limit * 1000))),
                '--protocol-version', str(c.version),
                '--counts-per-rev', str(c.counts_per_rev[0]), '--events', '1']
        env = dict(os.environ, ASAN_OPTIONS='abort_on_error=0:detect_leaks=1',
                   UBSAN_OPTIONS='print_stacktrace=1')
        self._process = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, bufsize=1,
                                         env=env)
        self._reader = threading.Thread(target=self._read, name='fw-host-reader', daemon=True)
        self._reader.start()
        self._ask('sync')
        return self

    def stop(self) -> int:
        """Quit the process; return its exit code (0 unless a sanitizer found an error)."""
        if self._process is None:
            return 0
        try:
            self._process.stdin.write('quit\n')
            self._process.stdin.flush()
        except (BrokenPipeError, ValueError):
            pass
        try:
            code = self._process.wait(timeout=REPLY_TIMEOUT)
        except subprocess.TimeoutExpired:
            self._process.kill()
            code = self._process.wait()
        self._reader.join(timeout=REPLY_TIMEOUT)
        self.stderr = self._process.stderr.read()
        self._process.stderr.close()
        self._process.stdin.close()
        self._process = None
        return code

    def __enter__(self) -> 'HostFirmware':
        """Start."""
        return self.start()

    def __exit__(self, *exc) -> None:
        """Stop; a nonzero exit (a sanitizer report) fails the test."""
        code = self.stop()
        assert code == 0, f'trms_fw_host exited with {code}:\n{self.stderr}'

    # -- the Emulator's interface ---------------------------------------------------------

    def inject(self, kind: str, count: int = 1) -> None:
        """Apply fault ``kind`` to the next ``count`` frames (``count`` may be negative)."""
        self._ask(f'fault {kind} {max(0, self.pending(kind) + count)}')

    def pending(self, kind: str) -> int:
        """Return how many ``kind`` faults are still to be applied."""
        return int(self._ask(f'pending {kind}', 'P').split()[2])

    @property
    def delay(self) -> float:
        """Return the reply delay [s]."""
        return self._delay

    @delay.setter
    def delay(self, seconds: float) -> None:
        self._delay = seconds
        self._ask(f'delay_us {int(seconds * 1e6)}')

    def unplug(self) -> None:
        """Pull the cable: the port vanishes, the firmware loses power (0 V)."""
        self._ask('unplug')

    def replug(self) -> None:
        """Plug back in: a new pty behind the same link, the firmware boots afresh."""
        self._ask('replug')

    def restart_firmware(self) -> None:
        """Reset the microcontroller without losing the port."""
        self._ask('restart')

    def flag_encoder_fault(self) -> None:
        """Make the next STATE report an illegal quadrature transition."""
        self._ask('encoder_fault')

    @property
    def plugged(self) -> bool:
        """Tell whether the port exists."""
        return os.path.lexists(self.link)

    @property
    def outputs(self) -> Tuple[float, float]:
        """Return the voltages on the motors now [V]."""
        self._ask('sync')
        with self._lock:
            return self.history[-1][1] if self.history else (0.0, 0.0)

    @property
    def armed(self) -> bool:
        """Tell whether the firmware follows commands now."""
        return self.status()['armed']

    def status(self) -> dict:
        """Return the firmware's session, armed, latch and counters."""
        fields = self._ask('status', 'S').split()[1:]
        names = ('session', 'armed', 'watchdog_latched', 'rx_errors', 'watchdog_trips')
        values = [int(v) for v in fields]
        return {n: (bool(v) if i < 3 else v) for i, (n, v) in enumerate(zip(names, values))}

    def truth(self) -> Reading:
        """Return the simulated rig's true angles and rates."""
        _, pitch, yaw, pitch_rate, yaw_rate = self._ask('truth', 'T').split()
        return Reading(float(pitch), float(pitch_rate), float(yaw), float(yaw_rate),
                       time.monotonic(), 0)

    def output_history(self) -> list:
        """Return the (time, (u_main, u_tail)) changes so far, a copy taken under the lock."""
        self._ask('sync')
        with self._lock:
            return list(self.history)

    def zeroed_at(self) -> Optional[float]:
        """Return when the outputs last went from nonzero to 0 V (monotonic), or None."""
        return last_zeroing(self.output_history())

    # -- internals ----------------------------------------------------------------------

    def _ask(self, command: str, answer: str = None) -> str:
        """Send ``command``; return its ``answer`` line (or the acknowledgement)."""
        self._process.stdin.write(command + '\n')
        self._process.stdin.flush()
        found = None
        deadline = time.monotonic() + REPLY_TIMEOUT
        while True:
            try:
                line = self._answers.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f'trms_fw_host did not answer {command!r}') from None
            if answer is not None and line.startswith(answer + ' '):
                found = line
            if line == f'K {command}':
                return found if answer is not None else line

    def _read(self) -> None:
        for line in self._process.stdout:
            line = line.rstrip('\n')
            kind = line[:1]
            if kind == 'O':
                _, t_us, main_mv, tail_mv = line.split()
                with self._lock:
                    self.output_changes += 1
                    self.history.append((int(t_us) * 1e-6,
                                         (int(main_mv) * 1e-3, int(tail_mv) * 1e-3)))
            elif kind == 'V':
                self.valid_frames += 1
                self.last_valid_rx = int(line.split()[1]) * 1e-6
            elif kind == 'B':
                _, boot_id, t_us = line.split()
                self.boots.append((int(boot_id), int(t_us) * 1e-6))
            elif kind in 'KTPS':
                self._answers.put(line)
