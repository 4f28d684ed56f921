"""The safety controller's perception with several cameras: one detector pass over all frames
of an instant, world-frame heads per camera, one tracker in world coordinates.

    camera_<name>.depth_image_16u (each camera) -> head_detector (one batched CNN call; or the
    geometric detector, or the CNN OR the geometric one, per camera) -> robot_self_filter_<k>
    and one_head_per_person_<k> (per camera, as in the one-camera chain; unless
    detector.robot_margin / min_head_separation is 0) -> head_locator (ellipsoid fit per camera,
    world frame) -> world_tracker (fusion, identities, lost-track rule) -> operator_states

With low-score continuation (``world_tracker.continue_score`` between 0 and the detector's
``score_threshold``; :func:`fused_thresholds`) the detectors report down to
``continue_score`` and the heads under ``score_threshold`` (those whose depth fits an upright
head) only continue the world tracker's reported tracks.

The detector and the locator are computed from the images (cached per new frame-set); the
tracker updates ``perception_config.processing_latency`` after each capture, as the one-camera
chain's SORT tracker and estimator do.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ZeroOrderHold

from barrierless.diagrams.station import POSITION_MEASURED, camera_port_name
from barrierless.models import resolve_weights_path
from barrierless.scenario import Scenario, camera_rate, protective_radius, scene_cameras
from barrierless.systems.combined_head_detector import CombinedHeadDetector
from barrierless.systems.covered_area import CameraFootprint, CellGeometry
from barrierless.systems.fused_surrogate import SurrogateHeads
from barrierless.systems.geometric_head_detector import GeometricHeadDetector
from barrierless.systems.head_locator import HeadLocator
from barrierless.systems.head_suppression import OneHeadPerPerson
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.perception_surrogate import SurrogateStatistics
from barrierless.systems.pinhole import camera_intrinsics
from barrierless.systems.robot_self_filter import RobotSelfFilter
from barrierless.systems.tracker import continuation_thresholds
from barrierless.systems.world_tracker import WorldTracker

if TYPE_CHECKING:  # the controller's robot model; imported for the annotation only
    from barrierless.diagrams.safety_controller import RobotModel

# The monitoring outputs of the fused chain.
FUSED_PERCEPTION_OUTPUTS = ("perception.heads", "perception.tracks")


def cell_geometry(scenario: Scenario, model: RobotModel) -> CellGeometry:
    """The base, the protective area, v_h and every camera's footprint, for the world tracker."""
    footprints = []
    for entry in scene_cameras(scenario):
        K, X_WC = model.camera_poses[entry.config.name]
        intrinsics = camera_intrinsics(entry.config)
        footprints.append(
            CameraFootprint(
                K=K,
                X_WC=X_WC,
                width=intrinsics.width(),
                height=intrinsics.height(),
                border_px=tuple(int(b) for b in entry.depth_noise.border_px),
            )
        )
    return CellGeometry(
        p_WBase_xy=np.asarray(model.p_WBase[:2], dtype=float),
        protective_radius=protective_radius(scenario),
        human_speed=scenario.ssm.human_speed,
        head_radius=scenario.perception_config.head_radius,
        footprints=tuple(footprints),
    )


def fused_thresholds(scenario: Scenario) -> tuple[float, float]:
    """(the score the fused chain's detectors run down to, the world tracker's
    ``start_score``): ``(world_tracker.continue_score, detector.score_threshold)`` with
    low-score continuation on, ``(detector.score_threshold, 0)`` with it off."""
    config = scenario.perception_config
    return continuation_thresholds(config.detector.score_threshold, config.world_tracker)


def _add_detectors(builder: DiagramBuilder, scenario: Scenario, model: RobotModel) -> list:
    """The detector(s): per camera, (the depth input port, the detections output port), down
    to the continuation's score when it is on (:func:`fused_thresholds`)."""
    config = scenario.perception_config
    threshold, start_score = fused_thresholds(scenario)
    cameras = [entry.config for entry in scene_cameras(scenario)]
    if config.detector.kind == "geometric":
        ports = []
        for k, camera in enumerate(cameras):
            K, X_WC = model.camera_poses[camera.name]
            detector = builder.AddNamedSystem(
                f"head_detector_{k}",
                GeometricHeadDetector(K=K, X_WC=X_WC, score_threshold=threshold),
            )
            ports.append(
                (detector.GetInputPort("depth_image_16u"), detector.GetOutputPort("detections"))
            )
        return ports
    # Imported here: the detector brings torch (seconds to import).
    from barrierless.systems.batched_head_detector import BatchedHeadDetector
    from barrierless.systems.head_detector import HeadDetectorModel

    if config.detector.kind == "cnn_or_geometric":
        # The union of both detectors, per camera (the CNN is then not batched).
        cnn = HeadDetectorModel.load(config.detector.weights)
        ports = []
        for k, camera in enumerate(cameras):
            K, X_WC = model.camera_poses[camera.name]
            detector = builder.AddNamedSystem(
                f"head_detector_{k}",
                CombinedHeadDetector(
                    model=cnn,
                    K=K,
                    X_WC=X_WC,
                    score_threshold=threshold,
                    start_score=start_score,
                ),
            )
            ports.append(
                (detector.GetInputPort("depth_image_16u"), detector.GetOutputPort("detections"))
            )
        return ports

    detector = builder.AddNamedSystem(
        "head_detector",
        BatchedHeadDetector(
            model=HeadDetectorModel.load(config.detector.weights),
            score_threshold=threshold,
            num_cameras=len(cameras),
        ),
    )
    return [
        (detector.GetInputPort(f"depth_image_16u_{k}"), detector.GetOutputPort(f"detections_{k}"))
        for k in range(len(cameras))
    ]


def add_detection_stages(
    builder: DiagramBuilder,
    scenario: Scenario,
    *,
    K: np.ndarray,
    X_WC,
    detections,
    depth_input: str,
    exported: set[str],
    suffix: str = "",
    start_score: float = 0.0,
):
    """Adds one camera's stages between its detector and the tracking: the robot self-filter
    (``robot_self_filter<suffix>``, unless ``detector.robot_margin`` is 0) and one head per
    person (``one_head_per_person<suffix>``, unless ``detector.min_head_separation`` is 0;
    detections under ``start_score``, the SORT tracker's continuation-only ones, never
    suppress the others).

    Both read the camera's exported depth input ``depth_input``; the filter reads the
    controller input ``ur3.position_measured``, exported here the first time (then in
    ``exported``). Returns the detections output port after the stages.
    """
    config = scenario.perception_config.detector
    if config.robot_margin > 0:
        self_filter = builder.AddNamedSystem(
            f"robot_self_filter{suffix}",
            RobotSelfFilter(
                K=K,
                X_WC=X_WC,
                directives_url=scenario.directives_file,
                margin_m=config.robot_margin,
            ),
        )
        builder.Connect(detections, self_filter.GetInputPort("detections"))
        builder.ConnectInput(depth_input, self_filter.GetInputPort("depth_image_16u"))
        measured = self_filter.GetInputPort(POSITION_MEASURED)
        if POSITION_MEASURED in exported:
            builder.ConnectInput(POSITION_MEASURED, measured)
        else:
            builder.ExportInput(measured, POSITION_MEASURED)
            exported.add(POSITION_MEASURED)
        detections = self_filter.GetOutputPort("detections")
    if config.min_head_separation > 0:
        one_head = builder.AddNamedSystem(
            f"one_head_per_person{suffix}",
            OneHeadPerPerson(
                K=K,
                X_WC=X_WC,
                min_separation_m=config.min_head_separation,
                start_score=start_score,
            ),
        )
        builder.Connect(detections, one_head.GetInputPort("detections"))
        builder.ConnectInput(depth_input, one_head.GetInputPort("depth_image_16u"))
        detections = one_head.GetOutputPort("detections")
    return detections


def add_fused_perception(
    builder: DiagramBuilder, scenario: Scenario, model: RobotModel, exported: set[str]
):
    """Adds the fused chain and exports its camera inputs and monitoring outputs; with the
    robot self-filter on, also the input ``ur3.position_measured`` (added to ``exported``).

    Returns:
        (the operator_states output port, its slot count).
    """
    config = scenario.perception_config
    cameras = [entry.config for entry in scene_cameras(scenario)]
    fps, capture_offset = camera_rate(scenario)
    start_score = fused_thresholds(scenario)[1]
    locator = builder.AddNamedSystem(
        "head_locator",
        HeadLocator(
            cameras=[model.camera_poses[c.name] for c in cameras],
            head_radius=config.head_radius,
            fit=config.locator_fit,
            merge_radius=config.world_tracker.merge_radius,
        ),
    )
    tracker = builder.AddNamedSystem(
        "world_tracker",
        WorldTracker(
            config=config.world_tracker,
            cell=cell_geometry(scenario, model),
            max_operators=config.max_operators,
            period=1.0 / fps,
            offset=capture_offset + config.processing_latency,
            start_score=start_score,
        ),
    )
    for k, (camera, (depth_input, detections)) in enumerate(
        zip(cameras, _add_detectors(builder, scenario, model), strict=True)
    ):
        name = camera_port_name(camera.name)
        builder.ExportInput(depth_input, name)
        builder.ConnectInput(name, locator.GetInputPort(f"depth_image_16u_{k}"))
        K, X_WC = model.camera_poses[camera.name]
        detections = add_detection_stages(
            builder,
            scenario,
            K=K,
            X_WC=X_WC,
            detections=detections,
            depth_input=name,
            exported=exported,
            suffix=f"_{k}",
            start_score=start_score,
        )
        builder.Connect(detections, locator.GetInputPort(f"detections_{k}"))
    builder.Connect(locator.GetOutputPort("heads"), tracker.GetInputPort("heads"))
    builder.ExportOutput(locator.GetOutputPort("heads"), "perception.heads")
    builder.ExportOutput(tracker.GetOutputPort("tracks"), "perception.tracks")
    return tracker.GetOutputPort("operator_states"), config.max_operators


def add_fused_perception_surrogate(
    builder: DiagramBuilder, scenario: Scenario, model: RobotModel, num_operators: int
):
    """The fused chain's stand-in: true states held at each capture -> :class:`SurrogateHeads`
    (named ``perception_surrogate``, its seed set per trial) -> the same WorldTracker as the
    rendered fused chain.

    Returns:
        (the true-states input port to export, the operator_states output port, its slots).
    """
    config = scenario.perception_config
    fps, capture_offset = camera_rate(scenario)
    cell = cell_geometry(scenario, model)
    at_capture = builder.AddNamedSystem(
        "truth_at_capture",
        ZeroOrderHold(1.0 / fps, STATE_SIZE * num_operators, capture_offset),
    )
    heads = builder.AddNamedSystem(
        "perception_surrogate",
        SurrogateHeads(
            statistics=SurrogateStatistics.load(resolve_weights_path(config.surrogate)),
            num_operators=num_operators,
            cameras=list(cell.footprints),
            head_radius=config.head_radius,
            period=1.0 / fps,
            capture_offset=capture_offset,
            seed=scenario.random_seed,
        ),
    )
    tracker = builder.AddNamedSystem(
        "world_tracker",
        WorldTracker(
            config=config.world_tracker,
            cell=cell,
            max_operators=config.max_operators,
            period=1.0 / fps,
            offset=capture_offset + config.processing_latency,
        ),
    )
    builder.Connect(at_capture.get_output_port(), heads.GetInputPort("true_states"))
    builder.Connect(heads.GetOutputPort("heads"), tracker.GetInputPort("heads"))
    return (
        at_capture.get_input_port(),
        tracker.GetOutputPort("operator_states"),
        config.max_operators,
    )
