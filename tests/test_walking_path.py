"""WalkingPath.position_xy: np.interp's values, bitwise, at random times, knots and ends."""

import numpy as np

from barrierless.systems.operators import WalkingPath


def test_position_is_np_interp_bitwise():
    rng = np.random.default_rng(5)
    for _ in range(300):
        k = int(rng.integers(1, 8))
        times = np.sort(rng.uniform(0.0, 20.0, k))
        if k > 2 and rng.random() < 0.4:
            times[1] = times[0]  # a zero-length segment (same time twice)
        xy = rng.uniform(-3.0, 3.0, (k, 2))
        path = WalkingPath(times=times, xy=xy)
        queries = np.concatenate([rng.uniform(-1.0, 21.0, 40), times, [np.nan]])
        for t in queries.tolist():
            expected = (np.interp(t, times, xy[:, 0]), np.interp(t, times, xy[:, 1]))
            got = path.position_xy(t)
            np.testing.assert_array_equal(got, expected, err_msg=f"t={t!r}")
            assert all(type(v) is float for v in got)
        np.testing.assert_array_equal(path.position(times[-1]), xy[-1])
