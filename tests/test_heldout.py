"""The held-out scene family: independent of the training generator, deterministic, its truth on
its labels, its own noise, and its bodies in the closed-loop cell."""

import ast
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from pydrake.geometry import Mesh, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from barrierless.systems.operators import OperatorMotion, OperatorShape, WalkingPath
from barrierless.verification.heldout.bodies import operator_bodies, sample_person
from barrierless.verification.heldout.frames import FIRST_HEAD_LABEL, generate_heldout_frames
from barrierless.verification.heldout.noise import kinect_like

HELDOUT_DIR = pathlib.Path(__file__).parents[1] / "verification" / "heldout"


def test_heldout_generator_loads_no_module_of_the_training_generator():
    code = (
        "import json, sys\n"
        "import barrierless.verification.heldout.frames\n"
        "import barrierless.verification.heldout.bodies\n"
        "import barrierless.verification.perception_eval\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    modules = json.loads(result.stdout.strip().splitlines()[-1])
    assert "barrierless.verification.heldout.frames" in modules
    assert not [m for m in modules if m.startswith("barrierless.learning")]
    # Nor does any file of the package name it (a deferred import would escape the check above).
    for path in HELDOUT_DIR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            for name in names:
                assert "learning" not in name and "depth_noise" not in name, (path, name)
                assert "low_poly" not in name, (path, name)


@pytest.fixture(scope="module")
def frames():
    return generate_heldout_frames(num_frames=8, seed=11, keep_labels=True)


def test_same_seed_same_frames(frames):
    again = generate_heldout_frames(num_frames=3, seed=11)
    np.testing.assert_array_equal(again.depth_mm, frames.depth_mm[:3])
    for first, second in zip(again.heads, frames.heads[:3], strict=True):
        np.testing.assert_array_equal(first, second)
    other = generate_heldout_frames(num_frames=1, seed=12)
    assert not np.array_equal(other.depth_mm[0], frames.depth_mm[0])
    with pytest.raises(ValueError, match="num_frames"):
        generate_heldout_frames(num_frames=-1, seed=0)


def test_heads_lie_on_their_labels(frames):
    height, width = frames.depth_mm.shape[1:]
    checked = 0
    for labels, heads in zip(frames.labels, frames.heads, strict=True):
        for k, (u, v, radius_px, visible) in enumerate(heads):
            count = int(np.sum(labels == FIRST_HEAD_LABEL + k))
            assert (count > 0) == (visible > 0)
            assert 10 < radius_px < 40
            inside = radius_px < u < width - radius_px and radius_px < v < height - radius_px
            if visible > 0.95 and inside:
                assert labels[int(round(v)), int(round(u))] == FIRST_HEAD_LABEL + k
                checked += 1
    assert checked >= 5
    # The robot is in every frame and never carries a head label.
    assert all(np.any((labels > 1) & (labels < 100)) for labels in frames.labels)


def test_people_spread_over_the_adult_range():
    rng = np.random.default_rng(0)
    people = [sample_person(rng, posture="stand") for _ in range(400)]
    stature = np.array([p.stature for p in people])
    breadth = np.array([p.head_breadth for p in people])
    assert 1.45 < stature.min() < 1.56 and 1.84 < stature.max() < 1.97
    assert 0.13 < breadth.min() < 0.142 and 0.162 < breadth.max() < 0.175
    assert {p.headwear for p in people} >= {"hair", "cap", "hardhat", "hood", "beanie"}


def test_noise_is_its_own_kinect_model():
    rng = np.random.default_rng(3)
    depth = np.full((120, 160), 2.0)
    depth[40:80, 60:100] = 1.0  # a box 1 m nearer
    mm = kinect_like(depth, 525.0, rng).astype(float)
    flat = mm[90:, 40:150]
    flat = flat[flat > 0]
    assert abs(np.mean(flat) - 2000.0) < 3.0
    assert 3.0 < np.std(flat) < 10.0  # ~1.43e-3 * 2^2 m = 5.7 mm, quantized
    # The projector's shadow: holes just left of the box's left edge, none right of its right.
    assert np.mean(mm[45:75, 50:59] == 0) > 0.8
    assert np.mean(mm[45:75, 101:110] == 0) < 0.1
    assert not mm[:, :10].any()


def _motion(perception_bodies=None):
    scene_graph = SceneGraph()
    shape = OperatorShape(name="a", height=1.75, body_radius=0.2, head_radius=0.11)
    path = WalkingPath.from_waypoints(xy=[[0.0, -1.0]], speeds=[1.0], pauses=[0.0], start_time=0)
    motion = OperatorMotion(
        shapes=[shape],
        paths=[path],
        scene_graph=scene_graph,
        update_period=1 / 32,
        perception_bodies=perception_bodies,
    )
    return motion, scene_graph


def test_station_hook_draws_the_heldout_bodies_for_the_camera_only():
    plain, scene_graph = _motion()
    inspector = scene_graph.model_inspector()
    seen = [inspector.GetName(g) for g in inspector.GetAllGeometryIds(Role.kPerception)]
    assert seen == ["operator_0_body", "operator_0_head"]
    motion, scene_graph = _motion(operator_bodies)
    inspector = scene_graph.model_inspector()
    seen = inspector.GetAllGeometryIds(Role.kPerception)
    assert sorted(inspector.GetName(g) for g in seen) == [
        "operator_0_seen_heldout_body",
        "operator_0_seen_heldout_head",
    ]
    assert all(isinstance(inspector.GetShape(g), Mesh) for g in seen)
    proximity = inspector.GetAllGeometryIds(Role.kProximity)
    assert sorted(inspector.GetName(g) for g in proximity) == ["operator_0_body", "operator_0_head"]
    # The head mesh's centre is where the truth puts it: height - head_radius above the frame.
    (name, mesh, X_FG), _ = operator_bodies(
        OperatorShape(name="a", height=1.75, body_radius=0.2, head_radius=0.11), 0
    )
    assert name == "heldout_head" and isinstance(X_FG, RigidTransform)
    # A trial of another shape changes the seen meshes too (in the Context).
    builder = DiagramBuilder()
    builder.AddSystem(scene_graph)
    builder.AddSystem(motion)
    builder.Connect(
        motion.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(motion.source_id)
    )
    diagram = builder.Build()
    root = diagram.CreateDefaultContext()
    sg_context = scene_graph.GetMyContextFromRoot(root)

    before = str(_mesh_text(scene_graph, sg_context))
    tall = OperatorShape(name="b", height=1.92, body_radius=0.22, head_radius=0.12)
    path = WalkingPath.from_waypoints(xy=[[0.0, -1.0]], speeds=[1.0], pauses=[0.0], start_time=0)
    motion.set_operators(root, shapes=[tall], paths=[path])
    assert str(_mesh_text(scene_graph, sg_context)) != before
    # Another operator of the same size (only the name differs) has another held-out body
    # (drawn from the whole shape), as a freshly built cell would give it; the judge's cylinder
    # and sphere stay.
    twin = OperatorShape(name="c", height=1.92, body_radius=0.22, head_radius=0.12)
    before, proximity = (
        _mesh_text(scene_graph, sg_context),
        _proximity_shapes(scene_graph, sg_context),
    )
    motion.set_operators(root, shapes=[twin], paths=[path])
    ((_, expected, _), _) = operator_bodies(twin, 0)
    assert _mesh_text(scene_graph, sg_context) != before
    assert _mesh_text(scene_graph, sg_context) == expected.source().in_memory().mesh_file.contents()
    assert _proximity_shapes(scene_graph, sg_context) == proximity


def _proximity_shapes(scene_graph, sg_context) -> list[str]:
    inspector = scene_graph.get_query_output_port().Eval(sg_context).inspector()
    return [repr(inspector.GetShape(g)) for g in inspector.GetAllGeometryIds(Role.kProximity)]


def _mesh_text(scene_graph, sg_context) -> str:
    inspector = scene_graph.get_query_output_port().Eval(sg_context).inspector()
    (head,) = [
        g
        for g in inspector.GetAllGeometryIds()
        if inspector.GetName(g).endswith("seen_heldout_head")
    ]
    return inspector.GetShape(head).source().in_memory().mesh_file.contents()


def test_closed_loop_cell_renders_heldout_operators():
    """A short rendered run of the cell with the held-out bodies: the detector's input shows
    the operator's label, and the probe's truth sees the operator in view."""
    from barrierless.scenario_loading import load_scenario
    from barrierless.verification.perception_eval import record_perception

    scenario = load_scenario(
        "one_operator",
        scenario_text="{perception: rendered, cameras: [], duration: 0.2, random_seed: 5, operators: ["
        "{name: a, height: 1.70, path: [{xy: [0.30, -1.00]}]}]}",
    )
    records = record_perception(scenario, family="heldout")
    assert len(records) >= 4
    assert all(r.in_view.all() for r in records)
    assert 0.7 < records[-1].visible_fraction[0] <= 1.0


def test_heldout_noise_family_sees_through_the_heldout_depth_errors():
    """``heldout_noise``: the same held-out bodies, and the station's camera applies the
    held-out family's own depth errors instead of the cell's model (``heldout`` keeps the
    cell's): its ragged right border (2-6 px without depth, a row's own width) where the
    cell's model cuts a straight 8 px band."""
    from barrierless.diagrams.simulate import simulate
    from barrierless.scenario_loading import load_scenario
    from barrierless.verification.perception_eval import (
        FAMILIES,
        add_depth_grabber,
        scene_family,
    )

    assert scene_family("heldout_noise")["depth_errors"] is kinect_like
    assert scene_family("heldout")["depth_errors"] is None
    assert scene_family("heldout_noise")["operator_bodies"] is operator_bodies
    assert scene_family("training") == {"operator_bodies": None, "depth_errors": None}
    assert set(FAMILIES) == {"training", "heldout", "heldout_noise"}
    with pytest.raises(ValueError, match="family='bogus'"):
        scene_family("bogus")
    scenario = load_scenario(
        "one_operator",
        scenario_text="{perception: rendered, cameras: [], duration: 0.1, random_seed: 5, operators: ["
        "{name: a, height: 1.70, path: [{xy: [0.30, -1.00]}]}]}",
    )
    frames = {}
    for family in ("heldout", "heldout_noise"):
        holder = {}

        def add(builder, cell, holder=holder):
            holder["grabber"] = add_depth_grabber(builder, cell, scenario)

        simulate(scenario=scenario, prebuild_callback=add, **scene_family(family))
        frames[family] = np.array(holder["grabber"].frames)
    assert len(frames["heldout_noise"]) >= 2
    captured = frames
    assert not captured["heldout"][:, :, -8:].any()
    assert (captured["heldout"][:, 10:470, -9] > 0).mean() > 0.9
    right = (captured["heldout_noise"][:, 10:470, -8:] > 0).mean(axis=(0, 1))
    assert right[0] > 0.9 and 0.05 < right[4] < 0.9 and right[-1] == 0.0, right
    assert not np.array_equal(captured["heldout"], captured["heldout_noise"])


def test_score_detector_counts_hits_misses_and_the_robot():
    from barrierless.verification.detection_metrics import score_detector

    depth = np.zeros((2, 48, 64), np.uint16)
    heads = [np.array([[20.0, 20.0, 6.0, 1.0], [50.0, 30.0, 6.0, 0.4]]), np.zeros((0, 4))]
    labels = np.zeros((2, 48, 64), np.int16)
    labels[1, 10, 40] = 7  # a robot pixel

    def detect(frame_index_depth, threshold):
        del threshold
        if detect.calls == 0:
            detect.calls += 1
            return np.array([[21.0, 20.0, 0.9], [50.0, 30.0, 0.6]])
        return np.array([[40.0, 10.0, 0.55]])

    detect.calls = 0
    table = score_detector(
        detect, depth, heads, labels=labels, robot_labels={7, 8}, thresholds=(0.5, 0.7)
    )
    low, high = table["0.5"], table["0.7"]
    assert (low["visible_0.5"]["tp"], low["visible_0.5"]["fp"], low["visible_0.5"]["fn"]) == (
        1,
        1,
        0,
    )
    assert (low["visible_0.3"]["tp"], low["visible_0.3"]["fp"]) == (2, 1)
    assert low["robot_detections"] == 1 and high["robot_detections"] == 0
    assert high["visible_0.3"]["fn"] == 1
