"""Per-frame random generators of the perception surrogates, made cheaply and bit for bit.

A surrogate draws frame k of a trial with seed s from
``np.random.Generator(np.random.PCG64(np.random.SeedSequence([s, k])))``, so that any frame of
any trial replays alone. Building that costs about 38 us here (the SeedSequence's entropy pool,
its state words, PCG64's construction), 300 times in a 10 s trial of the default cell: about
2.5 % of the trial's instructions (callgrind), 0.9 % this module's way (about 4 us a frame).
:class:`FrameGenerators` gives a Generator in exactly the same state, the frames of a seed
taken a block at a time:

- numpy's SeedSequence algorithm (NEP 19: fixed, so that seeded streams stay reproducible
  across numpy versions): the entropy ``[s, k]`` as 32-bit words, mixed into a pool of four
  words by its hash (multiply-xorshift with fixed constants, the multipliers advancing the same
  way whatever the data), then ``generate_state(4, uint64)`` from the pool. The constants'
  sequence does not depend on the data, so the pools of a block of frames are numpy operations
  on arrays of frames;
- PCG64's seeding from those four words (``pcg64_srandom_r``: the 128-bit state and increment
  from two LCG steps), in Python integers per frame, set as the bit generator's state.

The result is checked against numpy's own construction (tests/test_frame_rng.py: states and
draws equal for seeds of one to four words and frames across blocks); any other seed or frame
(negative, or a frame of 2^32 or more) is built the slow way.
"""

from __future__ import annotations

import numpy as np

_MASK32 = 0xFFFFFFFF
# numpy.random.bit_generator's SeedSequence constants.
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_MULT_L, _MIX_MULT_R = 0xCA01F9DD, 0x4973F715
_XSHIFT = 16
_POOL_SIZE = 4
# PCG64's 128-bit LCG multiplier (PCG_DEFAULT_MULTIPLIER_128).
_PCG_MULTIPLIER = (2549297995355413924 << 64) + 4865540595714422341
_MASK128 = (1 << 128) - 1


def _words(n: int) -> list[int]:
    """A non-negative integer as SeedSequence reads it: 32-bit words, least significant first."""
    if n == 0:
        return [0]
    words = []
    while n > 0:
        words.append(n & _MASK32)
        n >>= 32
    return words


def _seed_words(entropy: np.ndarray) -> list[list[int]]:
    """SeedSequence(row).generate_state(4, np.uint64) of every row of (N, L) uint32 entropy."""
    entropy = entropy.astype(np.uint64)  # products of two 32-bit words fit, masked after each
    count, length = entropy.shape
    hash_const = _INIT_A

    def hashmix(value: np.ndarray) -> np.ndarray:
        nonlocal hash_const
        value = (value ^ hash_const) & _MASK32
        hash_const = (hash_const * _MULT_A) & _MASK32
        value = (value * hash_const) & _MASK32
        return value ^ (value >> _XSHIFT)

    def mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        result = (_MIX_MULT_L * x - _MIX_MULT_R * y) & _MASK32
        return result ^ (result >> _XSHIFT)

    zero = np.zeros(count, dtype=np.uint64)
    pool = [hashmix(entropy[:, i] if i < length else zero) for i in range(_POOL_SIZE)]
    for source in range(_POOL_SIZE):
        for target in range(_POOL_SIZE):
            if source != target:
                pool[target] = mix(pool[target], hashmix(pool[source]))
    for source in range(_POOL_SIZE, length):
        for target in range(_POOL_SIZE):
            pool[target] = mix(pool[target], hashmix(entropy[:, source]))
    hash_const = _INIT_B
    halves = []
    for i in range(2 * 4):
        value = (pool[i % _POOL_SIZE] ^ hash_const) & _MASK32
        hash_const = (hash_const * _MULT_B) & _MASK32
        value = (value * hash_const) & _MASK32
        halves.append(value ^ (value >> _XSHIFT))
    state = np.stack([halves[2 * k] | (halves[2 * k + 1] << 32) for k in range(4)], axis=1)
    return state.tolist()


def _pcg64_state(words: list[int]) -> dict:
    """PCG64's state after seeding from generate_state's four 64-bit words."""
    initial = (words[0] << 64) | words[1]
    increment = ((((words[2] << 64) | words[3]) << 1) | 1) & _MASK128
    state = (increment + initial) & _MASK128  # state 0, one step, plus the initial state
    state = (state * _PCG_MULTIPLIER + increment) & _MASK128  # and one more step
    return {
        "bit_generator": "PCG64",
        "state": {"state": state, "inc": increment},
        "has_uint32": 0,
        "uinteger": 0,
    }


class FrameGenerators:
    """``np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, frame])))``, cheaply.

    Calling it returns **one and the same Generator object** each time, put in the state a new
    one would have: draw from it before the next call. The state words of a seed's frames are
    made ``block`` frames at a time and kept for the last few blocks (a memo of a pure function:
    nothing of a trial lives here).
    """

    def __init__(self, *, block: int = 512, kept_blocks: int = 4) -> None:
        if block < 1 or kept_blocks < 1:
            raise ValueError(f"block={block!r} and kept_blocks={kept_blocks!r} must be >= 1")
        self._block = int(block)
        self._kept = int(kept_blocks)
        self._blocks: dict[tuple[int, int], list[list[int]]] = {}
        self._bit_generator = np.random.PCG64(0)
        self._generator = np.random.Generator(self._bit_generator)

    def __call__(self, seed: int, frame: int) -> np.random.Generator:
        seed, frame = int(seed), int(frame)
        if seed < 0 or not 0 <= frame <= _MASK32:
            # What numpy does with these (a ValueError for a negative seed), the slow way.
            return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, frame])))
        index, offset = divmod(frame, self._block)
        words = self._blocks.get((seed, index))
        if words is None:
            if len(self._blocks) >= self._kept:
                self._blocks.pop(next(iter(self._blocks)))
            first = index * self._block
            last = min(first + self._block, _MASK32 + 1)
            seed_part = _words(seed)
            entropy = np.empty((last - first, len(seed_part) + 1), dtype=np.uint32)
            entropy[:, :-1] = seed_part
            entropy[:, -1] = np.arange(first, last, dtype=np.uint64)
            words = self._blocks[(seed, index)] = _seed_words(entropy)
        self._bit_generator.state = _pcg64_state(words[offset])
        return self._generator
