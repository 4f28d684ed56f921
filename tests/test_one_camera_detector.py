"""The one-camera chain's detector is built in one place for the controller and `perceive`."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.sensors import ImageDepth16U

from barrierless.diagrams.safety_controller import make_safety_controller, robot_model
from barrierless.scenario_loading import load_scenario
from barrierless.systems.one_camera_detector import one_camera_detector

KINDS = ("cnn", "geometric", "cnn_or_geometric")
SCENARIO = "one_operator"
# One operator standing in the one camera's view (the cell's world frame), a short run.
TEXT = (
    "{perception: rendered, cameras: [], duration: 0.2, operators: [{name: alice, "
    "start_time: 0.0, path: [{xy: [0.25, -0.68], speed: 1.0}]}]}"
)


def _scenario(kind: str, continue_score: float):
    return load_scenario(
        SCENARIO,
        scenario_text=(
            f"{TEXT[:-1]}, perception_config: {{detector: {{kind: {kind}}}, "
            f"tracker: {{continue_score: {continue_score}}}}}}}"
        ),
    )


@pytest.fixture(scope="module")
def frame():
    """The one camera's last depth frame (mm) of a person standing in view."""
    from barrierless.verification.perception_eval import record_depth_frames

    return record_depth_frames(load_scenario(SCENARIO, scenario_text=TEXT)).depth_mm[-1]


@pytest.mark.parametrize("continue_score", [0.0, 0.25])
@pytest.mark.parametrize("kind", KINDS)
def test_controller_and_perceive_detect_alike(kind, continue_score, frame):
    """The safety controller's `head_detector` and `perceive`'s chain give the same detections
    of one frame, down to the continuation's score when it is on."""
    from barrierless.apps.perceive import OfflineChain
    from barrierless.scenario import scenario_ssm

    scenario = _scenario(kind, continue_score)
    config = scenario.perception_config
    camera = scenario.camera
    K, X_WC = robot_model(scenario).camera_poses[camera.name]

    controller = make_safety_controller(scenario)
    detector = controller.GetSubsystemByName("head_detector")
    context = detector.CreateDefaultContext()
    image = ImageDepth16U(frame.shape[1], frame.shape[0])
    np.asarray(image.mutable_data)[:, :, 0] = frame
    detector.GetInputPort("depth_image_16u").FixValue(context, image)
    in_controller = detector.GetOutputPort("detections").Eval(context)

    chain = OfflineChain(
        camera=camera, X_RC=X_WC, p_RBase_xy=[0.0, 0.0], ssm=scenario_ssm(scenario), config=config
    )
    np.testing.assert_array_equal(chain._raw_detect(frame), in_controller)

    built, start_score = one_camera_detector(config, K=K, X_WC=X_WC)
    assert type(built) is type(detector)
    np.testing.assert_array_equal(built.detect(frame), in_controller)
    lowest = continue_score if continue_score else config.detector.score_threshold
    assert start_score == (config.detector.score_threshold if continue_score else 0.0)
    assert len(in_controller) and (in_controller[:, 2] >= lowest).all()


def test_continuation_keeps_every_detection_at_the_threshold(frame):
    """With continuation on, the CNN reports its detections down to ``continue_score``: a
    superset of those at the threshold (the low ones only feed the tracker's reported tracks)."""
    scenario_off, scenario_on = _scenario("cnn", 0.0), _scenario("cnn", 0.25)
    K, X_WC = robot_model(scenario_off).camera_poses[scenario_off.camera.name]
    off, _ = one_camera_detector(scenario_off.perception_config, K=K, X_WC=X_WC)
    on, start = one_camera_detector(scenario_on.perception_config, K=K, X_WC=X_WC)
    full, low = off.detect(frame), on.detect(frame)
    np.testing.assert_array_equal(low[low[:, 2] >= start], full)
    assert (low[:, 2] >= 0.25).all()


def test_missing_weights_are_named():
    scenario = _scenario("cnn", 0.25)
    config = dataclasses.replace(
        scenario.perception_config,
        detector=dataclasses.replace(
            scenario.perception_config.detector, weights="/nonexistent/weights.pt"
        ),
    )
    K, X_WC = robot_model(scenario).camera_poses[scenario.camera.name]
    with pytest.raises(FileNotFoundError, match="/nonexistent/weights.pt"):
        one_camera_detector(config, K=K, X_WC=X_WC)
