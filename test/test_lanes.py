"""Tests of trms_afc.base.lanes: the noise streams one rig and N lanes draw from."""

import numpy as np

from trms_afc.base.lanes import NOISE_BLOCK
from trms_afc.base.lanes import NoiseStream
from trms_afc.base.lanes import seed_streams


def test_next_and_take_interleaved_give_the_generator_s_own_stream():
    # The ROS driver draws one at a time (next), the simulation segments at once (take):
    # either way, across block refills, the same numbers in the same order.
    count = 3 * NOISE_BLOCK + 5
    for seed in (11, [11, 12, 13]):
        generators, lanes = seed_streams(seed)
        stream = NoiseStream(generators, lanes, 2)
        drawn = []
        while len(drawn) < count:
            drawn.append(np.asarray(stream.next(), dtype=float))
            part = stream.take(700)
            drawn.extend(part[..., 0] if lanes is None else part)
        drawn = np.array(drawn[:count])
        seeds = [seed] if lanes is None else seed
        expected = np.stack([np.random.default_rng(s).standard_normal((count, 2))
                             for s in seeds], axis=-1)
        assert np.array_equal(drawn, expected[..., 0] if lanes is None else expected)


def test_one_rig_s_next_is_a_list_of_floats_and_take_an_array():
    generators, lanes = seed_streams(5)
    stream = NoiseStream(generators, lanes, 2)
    row = stream.next()
    assert isinstance(row, list) and all(isinstance(v, float) for v in row)
    assert stream.take(0).shape == (0, 2, 1) and stream.take(3).shape == (3, 2, 1)
