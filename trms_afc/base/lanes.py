"""
Lanes: N rig variants side by side, one entry per lane in every array.

The core classes (``afc.AfcAxis``, ``pid.PidAxis``, ``observer.AccelerationObserver``,
``sensing.Sensor``, ``wind.WindModel``, ``plant.Plant``) run one rig (the ROS nodes and
``simulation.simulate``) or N of them (``simulation.simulate_batch``) through the same
compiled kernels (``base.jit``): a kernel loops over the lanes and does, per lane, exactly
what it does for one rig. Arrays always have the lanes as their last axis (Theta is
(25, N)); parameters and gains reach the kernels as tables of one row per name (``table``).
"""

from typing import Sequence
from typing import Union

import numpy as np

NOISE_BLOCK = 1024  # noise samples drawn per call of the generator (same stream as 1 by 1)


def lane_count(lanes) -> int:
    """Validate a ``lanes`` argument: None (scalar mode) or a positive int."""
    if lanes is None:
        return None
    n = int(lanes)
    if n < 1:
        raise ValueError(f'lanes must be a positive number of lanes, got {lanes}')
    return n


def table(values, columns: Sequence[str], lanes: int) -> np.ndarray:
    """
    Return the (len(columns), lanes) float table of the named attributes of ``values``.

    What a kernel reads parameters or gains from: each attribute a float, a bool (1.0 /
    0.0) or one value per lane (an (N,) array); one row per name.
    """
    out = np.empty((len(columns), lanes))
    for row, name in enumerate(columns):
        out[row] = np.asarray(getattr(values, name), dtype=float)
    return out


def seed_streams(seed: Union[int, Sequence[int]], offset: int = 0):
    """Return (generators, lanes) for an int seed (lanes None) or a sequence of N seeds."""
    if isinstance(seed, (int, np.integer)):
        return [np.random.default_rng(int(seed) + offset)], None
    seeds = [int(s) + offset for s in seed]
    if not seeds:
        raise ValueError('a batch needs at least one seed')
    return [np.random.default_rng(s) for s in seeds], len(seeds)


class NoiseStream:
    """
    Standard normal samples of ``width`` per draw, from one generator per lane.

    They are drawn ``NOISE_BLOCK`` draws at a time; a numpy Generator gives the same stream
    whatever the block size, so this only saves the per-call cost. ``next()`` returns a list of
    ``width`` floats (one generator) or an array (width, N) (lanes); ``take(count)`` an array.
    """

    def __init__(self, generators, lanes, width: int):
        self._generators = generators
        self._lanes = lanes
        self._width = width
        self._block = np.empty((0, width))
        self._rows = None   # the block as lists of floats, built at the first next() of it
        self._next = 0

    def next(self):
        """Return the next draw."""
        if self._next >= len(self._block):
            self._refill()
        if self._rows is None:
            # One rig's draw a tick (the ROS driver): indexing a list beats an array row.
            self._rows = self._block.tolist() if self._lanes is None else self._block
        row = self._rows[self._next]
        self._next += 1
        return row

    def take(self, count: int) -> np.ndarray:
        """Return the next ``count`` draws as one array (count, width, lanes or 1)."""
        parts = []
        while count > 0:
            if self._next >= len(self._block):
                self._refill()
            n = min(count, len(self._block) - self._next)
            part = self._block[self._next:self._next + n]
            parts.append(part[..., None] if self._lanes is None else part)
            self._next += n
            count -= n
        if not parts:
            return np.empty((0, self._width, self._lanes or 1))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _refill(self) -> None:
        shape = (NOISE_BLOCK, self._width)
        if self._lanes is None:
            self._block = self._generators[0].standard_normal(shape)
        else:
            self._block = np.stack([g.standard_normal(shape) for g in self._generators],
                                   axis=-1)
        self._rows = None
        self._next = 0
