"""The shipped head detector on people of the anthropometric extremes (alone and shoulder to
shoulder, in both scene families) and on the arm alone in a sample of poses."""

import math

import numpy as np
import pytest

from barrierless.learning.people import (
    ANTHROPOMETRY_MM,
    NUM_ANTHROPOMETRIC_HEADS,
    NUM_NECKS,
    NUM_SHOULDERS,
    Person,
    person_poses,
)
from barrierless.learning.scenes import SceneGenerator
from barrierless.scenario import DepthNoise, default_camera
from barrierless.systems.head_detector import HeadDetectorModel
from barrierless.systems.head_suppression import suppress_duplicate_heads
from barrierless.systems.pinhole import intrinsic_matrix
from barrierless.verification.heldout.bodies import ANSUR_II_MEAN_SD_MM, HeldoutPerson
from barrierless.verification.heldout.frames import HeldoutSceneGenerator

TOLERANCE_PX = 8.0
THRESHOLD = 0.5
# ANSUR II: the 5th percentile of the women and the 95th of the men, z = 1.645.
Z95 = 1.645


@pytest.fixture(scope="module")
def model() -> HeadDetectorModel:
    return HeadDetectorModel.load("package://barrierless/head_detector.pt")


@pytest.fixture(scope="module")
def training_generator() -> SceneGenerator:
    return SceneGenerator(default_camera(), DepthNoise())


@pytest.fixture(scope="module")
def heldout_generator() -> HeldoutSceneGenerator:
    return HeldoutSceneGenerator()


def _assert_found_alone(detections: np.ndarray, heads: np.ndarray) -> None:
    """Every head found within TOLERANCE_PX, and nothing else detected."""
    assert len(detections) == len(heads), (detections, heads)
    for u, v, *_ in heads:
        error = np.hypot(detections[:, 0] - u, detections[:, 1] - v)
        assert error.min() <= TOLERANCE_PX, (detections, heads)


def _training_person(extreme: str, generator: SceneGenerator) -> Person:
    k = 0 if extreme == "p5" else 1
    stature = ANTHROPOMETRY_MM["stature"][k] / 1000
    return Person(
        xy=np.zeros(2),
        yaw=0.0,
        height=stature,
        head=0 if k == 0 else NUM_ANTHROPOMETRIC_HEADS - 1,
        body=0 if k == 0 else 5,
        shoulders=0 if k == 0 else NUM_SHOULDERS - 1,
        neck=0 if k == 0 else NUM_NECKS - 1,
        drop=ANTHROPOMETRY_MM["crown_to_shoulder_drop"][k] / 1000,
        hat=None,
        hair=False,
        arms="none",
        lean=np.zeros(2),
    )


@pytest.mark.parametrize("arrangement", ["p5", "p95", "shoulder_to_shoulder"])
def test_training_family_extremes_are_found(model, training_generator, arrangement):
    generator = training_generator
    generator.plant.SetPositions(generator.plant_context, generator.arm, generator.home_q)
    X_WB = generator.X_WB_nominal
    X_WC = X_WB @ generator.X_BC
    names = ["p5", "p95"] if arrangement == "shoulder_to_shoulder" else [arrangement]
    people = [_training_person(name, generator) for name in names]
    centre = generator._pixel_to_floor_xy(X_WC, np.array([320.0, 240.0]), 1.6)
    people[0].xy = centre
    if len(people) == 2:  # side by side, the large one's shoulder against the small one's
        gap = people[0].half_width(generator.pool) + people[1].half_width(generator.pool)
        people[1].xy = people[0].xy + [0.0, gap]
    poses: dict = {}
    for person in people:
        person_poses(np.random.default_rng(0), person, generator.pool, poses, [], [])
    depth_mm, heads, *_ = generator.render(np.random.default_rng(1), people, poses, X_WB, False)
    assert np.all(heads[:, 3] > 0.9)
    detections = model.detect(depth_mm, THRESHOLD)
    _assert_found_alone(detections, heads)
    # One head per person keeps both heads of two people shoulder to shoulder.
    K = intrinsic_matrix(default_camera())
    _assert_found_alone(suppress_duplicate_heads(detections, depth_mm, K, X_WC), heads)


def _heldout_person(extreme: str) -> HeldoutPerson:
    sex, z = ("female", -Z95) if extreme == "p5" else ("male", Z95)

    def m(name: str) -> float:
        mean, sd = ANSUR_II_MEAN_SD_MM[name][sex]
        return (mean + z * sd) / 1000

    return HeldoutPerson(
        stature=m("stature"),
        top=m("stature"),
        head_length=m("head_length"),
        head_breadth=m("head_breadth"),
        head_height=m("head_height"),
        drop=m("crown_to_shoulder_drop"),
        shoulder_breadth=m("shoulder_breadth_bideltoid"),
        chest_depth=m("chest_depth"),
        neck_breadth=m("neck_breadth"),
        headwear="hair",
        hair_volume=0.01,
        arms="down",
        bend=0.0,
        head_yaw=0.4,
        head_pitch=0.1,
        arm_angles=(0.5,) * 6,
    )


@pytest.mark.parametrize("arrangement", ["p5", "p95", "shoulder_to_shoulder"])
def test_heldout_family_extremes_are_found(model, heldout_generator, arrangement):
    generator = heldout_generator
    generator.plant.SetPositions(generator.plant_context, generator.arm, np.zeros(6))
    X_WB = generator.X_WB_nominal
    X_WC = X_WB @ generator.X_BD
    names = ["p5", "p95"] if arrangement == "shoulder_to_shoulder" else [arrangement]
    people = [_heldout_person(name) for name in names]
    xy = generator._ray_to_height(X_WC, [320.0, 240.0], 1.6)
    placed = [(people[0], xy, 0.0)]
    if len(people) == 2:
        gap = people[0].shoulder_breadth / 2 + people[1].shoulder_breadth / 2
        placed.append((people[1], xy + [0.0, gap], 0.0))
    depth_mm, heads, *_ = generator.render(
        np.random.default_rng(2), placed, X_WB, False, clutter=False
    )
    assert np.all(heads[:, 3] > 0.9)
    detections = model.detect(depth_mm, THRESHOLD)
    _assert_found_alone(detections, heads)
    K = intrinsic_matrix(default_camera())
    _assert_found_alone(suppress_duplicate_heads(detections, depth_mm, K, X_WC), heads)


def test_the_arm_alone_is_never_a_head(model, training_generator, heldout_generator):
    """The arm and gripper in 40 random poses of each family's sampler (reaching, folded,
    over the table), no people: no detection at the operating threshold."""
    rng = np.random.default_rng(77)
    generator = training_generator
    for k in range(40):
        reach = None if k % 2 else np.array([math.cos(k), math.sin(k)]) * 0.9
        generator._sample_robot(rng, reach)
        depth_mm, *_ = generator.render(rng, [], {}, generator.X_WB_nominal, False)
        assert len(model.detect(depth_mm, THRESHOLD)) == 0, (
            k,
            generator.plant.GetPositions(generator.plant_context, generator.arm),
        )
    generator = heldout_generator
    for k in range(40):
        generator._robot(rng)
        depth_mm, *_ = generator.render(rng, [], generator.X_WB_nominal, False, clutter=False)
        assert len(model.detect(depth_mm, THRESHOLD)) == 0, k
