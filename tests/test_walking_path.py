"""WalkingPath.position_xy: np.interp's values, bitwise, at random times, knots and ends; and
its crouches."""

import numpy as np
import pytest

from barrierless.systems.operators import CROUCH_MOVE_S, WalkingPath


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


def _walk(crouches, pauses=(0.0, 3.0, 1.0)):
    return WalkingPath.from_waypoints(
        xy=[[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]],
        speeds=[1.0, 2.0, 1.0],
        pauses=list(pauses),
        start_time=0.5,
        crouches=crouches,
    )


def test_a_crouch_lowers_the_head_during_its_pause_and_moves_nothing_else():
    standing = _walk(None)
    crouching = _walk([None, 0.6, 0.4])
    assert standing.drops is None and _walk([0.0, 0.0, None]).drops is None
    times = np.linspace(-1.0, 10.0, 2201).tolist()
    for t in times:
        assert crouching.position_xy(t) == standing.position_xy(t), t
        np.testing.assert_array_equal(crouching.velocity(t), standing.velocity(t))
        assert standing.drop(t) == 0.0
    # Waypoint 1: reached at 1.5 s, paused 3 s; waypoint 2: reached at 5.5 s, paused 1 s.
    drop = np.array([crouching.drop(t) for t in times])
    t = np.array(times)
    np.testing.assert_array_equal(drop[(t <= 1.5) | ((t >= 4.5) & (t <= 5.5)) | (t >= 6.5)], 0.0)
    np.testing.assert_allclose(drop[(t >= 1.5 + CROUCH_MOVE_S) & (t <= 4.5 - CROUCH_MOVE_S)], 0.6)
    assert crouching.drop(1.5 + CROUCH_MOVE_S / 2) == pytest.approx(0.3)
    # A pause shorter than two moves: down over its first half, up over its second.
    assert crouching.drop(6.0) == pytest.approx(0.4)
    assert crouching.drop(5.75) == pytest.approx(0.2)
    assert np.all(np.abs(np.diff(drop)) <= 0.6 / CROUCH_MOVE_S * (t[1] - t[0]) + 1e-12)


@pytest.mark.parametrize(
    ("crouches", "pauses"),
    [([None, -0.1, None], (0.0, 3.0, 1.0)), ([0.3, None, None], (0.0, 3.0, 1.0))],
    ids=["negative", "without a pause"],
)
def test_a_crouch_needs_a_pause_and_a_depth(crouches, pauses):
    with pytest.raises(ValueError, match="crouches"):
        _walk(crouches, pauses)
