"""The training family's depth-error variety: the projector shadow's geometry and the drawn
error models."""

import numpy as np
import pytest

from barrierless.learning.noise_variety import (
    PERFECT_DEPTH_SHARE,
    projector_shadow,
    sample_depth_noise,
)
from barrierless.scenario import DepthNoise
from barrierless.systems.depth_noise import check_noise

FOCAL_PX = 525.0
BASELINE_M = 0.075


def _box_on_floor(z_box: float = 1.5, z_floor: float = 3.45) -> np.ndarray:
    depth = np.full((3, 300), z_floor)
    depth[:, 100:151] = z_box
    return depth


@pytest.mark.parametrize("side", [1, -1])
def test_shadow_falls_beside_the_edge_as_wide_as_the_disparity_step(side):
    depth = _box_on_floor()
    shadow = projector_shadow(depth, focal_px=FOCAL_PX, baseline_m=BASELINE_M, side=side)
    width = FOCAL_PX * BASELINE_M * (1 / 1.5 - 1 / 3.45)  # 14.8 px
    columns = np.flatnonzero(shadow[0])
    assert len(columns) == int(width)
    if side == 1:
        assert columns[0] == 151 and columns[-1] < 151 + width
    else:
        assert columns[-1] == 99 and columns[0] > 99 - width
    # Every row alike; the box itself and the floor on the other side stay lit.
    assert (shadow == shadow[0]).all()
    assert not shadow[:, 100:151].any()


def test_no_shadow_on_a_flat_or_sloping_surface_and_none_from_missing_returns():
    flat = np.full((2, 200), 2.0)
    slope = np.tile(np.linspace(1.5, 3.0, 200), (2, 1))
    for depth in (flat, slope, slope[:, ::-1]):
        for side in (1, -1):
            assert not projector_shadow(
                depth, focal_px=FOCAL_PX, baseline_m=BASELINE_M, side=side
            ).any()
    holes = np.full((1, 50), 3.0)
    holes[0, 10:20] = np.inf
    holes[0, 30:35] = 0.0
    assert not projector_shadow(holes, focal_px=FOCAL_PX, baseline_m=BASELINE_M, side=1).any()


def test_shadow_rejects_bad_arguments():
    depth = _box_on_floor()
    with pytest.raises(ValueError, match="side=0"):
        projector_shadow(depth, focal_px=FOCAL_PX, baseline_m=BASELINE_M, side=0)
    with pytest.raises(ValueError, match="baseline_m=0"):
        projector_shadow(depth, focal_px=FOCAL_PX, baseline_m=0, side=1)
    with pytest.raises(ValueError, match="shape"):
        projector_shadow(depth[0], focal_px=FOCAL_PX, baseline_m=BASELINE_M, side=1)


def test_drawn_error_models_are_valid_seeded_and_span_the_ranges():
    nominal = DepthNoise()
    draws = [sample_depth_noise(np.random.default_rng([7, i]), nominal) for i in range(400)]
    again = [sample_depth_noise(np.random.default_rng([7, i]), nominal) for i in range(400)]
    assert draws == again
    enabled = [n for n in draws if n.enabled]
    for noise in enabled:
        check_noise(noise)
        assert noise.baseline == nominal.baseline and noise.max_range == nominal.max_range
    perfect = 1 - len(enabled) / len(draws)
    assert abs(perfect - PERFECT_DEPTH_SHARE) < 0.05
    holes = np.array([n.edge_hole_probability for n in enabled])
    axial = np.array([n.axial_b / nominal.axial_b for n in enabled])
    assert holes.min() < 0.05 and holes.max() > 0.95
    assert axial.min() < 0.1 and axial.max() > 2.8


def test_variety_changes_the_depth_errors_only():
    from barrierless.learning.frames import generate_frames

    plain = generate_frames(num_frames=4, seed=31337)
    varied = generate_frames(num_frames=4, seed=31337, noise_variety=True)
    for a, b in zip(plain.heads, varied.heads, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(plain.X_WC, varied.X_WC)
    assert any((a != b).mean() > 0.1 for a, b in zip(plain.depth_mm, varied.depth_mm, strict=True))
