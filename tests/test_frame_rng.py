"""FrameGenerators: numpy's SeedSequence([seed, frame]) PCG64 generator, bit for bit."""

import numpy as np
import pytest

from barrierless.systems.frame_rng import FrameGenerators


def _numpy(seed, frame):
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, frame])))


# Seeds of one to four 32-bit words (the sampler's trial seeds can be large), frames across
# block boundaries and at the last one-word frame.
SEEDS = [0, 1, 7, 2**32 - 1, 2**32, 12345678901234567890, 2**100 + 7, 2**127 + 3]
FRAMES = [0, 1, 2, 511, 512, 513, 1000, 2**32 - 1]


@pytest.mark.parametrize("seed", SEEDS)
def test_states_and_draws_equal_numpys(seed):
    generators = FrameGenerators()
    for frame in FRAMES:
        expected = _numpy(seed, frame)
        got = generators(seed, frame)
        assert got.bit_generator.state == expected.bit_generator.state, (seed, frame)
        # The draws the surrogates make: uniforms, then normals (ziggurat, its own rejections).
        np.testing.assert_array_equal(got.random((3, 5)), expected.random((3, 5)))
        np.testing.assert_array_equal(
            got.standard_normal((3, 5, 3)), expected.standard_normal((3, 5, 3))
        )


def test_random_seeds_and_frames_in_any_order():
    rng = np.random.default_rng(0)
    generators = FrameGenerators(block=16, kept_blocks=2)  # blocks made and dropped often
    for _ in range(300):
        seed = int(rng.integers(0, 2**63))
        frame = int(rng.integers(0, 100))
        assert (
            generators(seed, frame).bit_generator.state == _numpy(seed, frame).bit_generator.state
        )


def test_a_draw_in_between_does_not_carry_over():
    generators = FrameGenerators()
    generators(5, 3).random(1000)  # the shared Generator advanced
    np.testing.assert_array_equal(generators(5, 3).random(4), _numpy(5, 3).random(4))


def test_outside_the_fast_path_it_is_numpys():
    generators = FrameGenerators()
    big = 2**32 + 5
    np.testing.assert_array_equal(generators(3, big).random(4), _numpy(3, big).random(4))
    with pytest.raises(ValueError):
        generators(-1, 0)
    with pytest.raises(ValueError, match="block"):
        FrameGenerators(block=0)
