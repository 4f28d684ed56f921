"""The perception surrogate: visibility, track logic, seeds, the fit, and the cell with it."""

import dataclasses
import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from barrierless.diagrams.safety_controller import robot_model
from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.systems.perception_surrogate import (
    PerceptionSurrogate,
    SurrogateStatistics,
    head_visibility,
    head_visibility_by_grid,
    head_visibility_of,
)
from barrierless.systems.pinhole import project_points
from barrierless.verification.surrogate_fit import fit_surrogate
from barrierless.verification.zone_metrics import FrameRecord

PERIOD = 1.0 / 30.0


def _stats(p: float, *, sigma: float = 0.0, bias=(0.0, 0.0)) -> SurrogateStatistics:
    return SurrogateStatistics(
        visibility_edges=(0.0, 0.5, 1.0 + 1e-9),
        border_edges_px=(0.0, 1e9),
        detection_probability=((p,), (p,)),
        horizontal_bias_m=tuple(bias),
        horizontal_covariance_m2=((sigma**2, 0.0), (0.0, sigma**2)),
        height_bias_m=0.0,
        height_sigma_m=0.0,
    )


def test_head_visibility_counts_the_disc_inside_the_valid_depth_area():
    visible, border = head_visibility(
        np.array([[320.0, 240.0], [8.0, 240.0], [-50.0, 240.0]]),
        np.array([20.0, 20.0, 20.0]),
        width=640,
        height=480,
        border_px=[8, 8, 4, 4],
    )
    # The valid area spans v in [4, 475]: the centre is 235 px from its bottom edge.
    assert visible[0] == 1.0 and border[0] == pytest.approx(235.0)
    assert 0.4 < visible[1] < 0.6 and border[1] == 0.0  # centred on the edge: about half
    assert visible[2] == 0.0


def test_one_heads_visibility_on_floats_is_head_visibilitys():
    """head_visibility_of (the fused surrogate's, one head at a time) gives head_visibility's
    values exactly: heads inside, outside and cut by every edge, tiny to huge."""
    rng = np.random.default_rng(3)
    uv = np.column_stack([rng.uniform(-80, 720, 4000), rng.uniform(-80, 560, 4000)])
    radius = 10.0 ** rng.uniform(-1, 2.3, 4000)
    visible, border = head_visibility(uv, radius, width=640, height=480, border_px=[8, 8, 4, 4])
    bounds = (8.0, 4.0, 631.0, 475.0)
    got = [head_visibility_of(u, v, r, bounds) for (u, v), r in zip(uv, radius, strict=True)]
    assert [g[0] for g in got] == visible.tolist()
    assert [g[1] for g in got] == border.tolist()
    assert np.mean((visible > 0) & (visible < 1)) > 0.1  # plenty cut by an edge


def test_statistics_check_their_shape_and_round_trip_through_json(tmp_path):
    stats = _stats(0.9, sigma=0.01)
    assert SurrogateStatistics.from_json(stats.to_json()) == stats
    with pytest.raises(ValueError, match="shape"):
        dataclasses.replace(stats, detection_probability=((0.5,),))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        dataclasses.replace(stats, detection_probability=((1.5,), (0.5,)))
    bad = tmp_path / "s.json"
    bad.write_text(stats.to_json().replace('"source"', '"sauce"'))
    with pytest.raises(ValueError, match=r"s\.json.*sauce"):
        SurrogateStatistics.load(bad)
    with pytest.raises(ValueError, match="do not exist"):
        SurrogateStatistics.load(tmp_path / "missing.json")


def _default_camera_surrogate(stats, **settings) -> PerceptionSurrogate:
    """A PerceptionSurrogate behind the one-camera cell's camera (640 x 480, the Kinect border
    band, head radius 0.11 m, the camera period); ``settings`` give the rest."""
    scenario = load_scenario("one_camera")
    K, X_WC = robot_model(scenario).camera_poses[scenario.camera.name]
    return PerceptionSurrogate(
        statistics=stats,
        K=K,
        X_WC=X_WC,
        width=640,
        height=480,
        border_px=[8, 8, 4, 4],
        head_radius=0.11,
        period=PERIOD,
        **settings,
    )


def _run(stats, walker_xy, *, duration=1.0, seed=0, min_hits=2, max_age=3, velocity=(0, 0)):
    """One operator (head top 1.75 m) standing at / moving from walker_xy, seen by the surrogate."""
    builder = DiagramBuilder()
    surrogate = builder.AddSystem(
        _default_camera_surrogate(
            stats,
            num_operators=1,
            max_operators=3,
            min_hits=min_hits,
            max_age=max_age,
            offset=0.0,
            seed=seed,
        )
    )

    times = np.array([0.0, duration])
    start = np.array([walker_xy[0], walker_xy[1], 1.75, 1.0])
    end = start + np.array([velocity[0], velocity[1], 0.0, 0.0]) * duration
    truth = builder.AddSystem(
        TrajectorySource(PiecewisePolynomial.FirstOrderHold(times, np.column_stack([start, end])))
    )
    builder.Connect(truth.get_output_port(), surrogate.GetInputPort("true_states"))
    logger = LogVectorOutput(surrogate.GetOutputPort("operator_states"), builder, PERIOD)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(simulator.get_context())
    return log.sample_times(), log.data().T.reshape(-1, 3, 4)


IN_VIEW = (0.25, -0.68)  # the table's edge on the camera's side: red, in view


def test_a_sure_detector_reports_after_min_hits_at_the_true_position():
    t, states = _run(_stats(1.0), IN_VIEW, min_hits=3)
    present = states[:, 0, 3] > 0.5
    # Captures at 0, 1/30, 2/30: reported from the third one on.
    assert not present[t < 2 * PERIOD - 1e-9].any()
    assert present[t > 2 * PERIOD + 1e-9].all()
    np.testing.assert_allclose(states[present, 0, :2], np.tile(IN_VIEW, (present.sum(), 1)))
    assert not (states[:, 1:, 3] > 0.5).any()  # one operator, one slot


def test_out_of_view_or_never_detected_is_never_reported():
    _, states = _run(_stats(1.0), (0.0, 2.0))  # the +y side: outside the image
    assert not (states[:, :, 3] > 0.5).any()
    _, states = _run(_stats(0.0), IN_VIEW)
    assert not (states[:, :, 3] > 0.5).any()


def test_a_track_coasts_for_max_age_frames_after_its_head_leaves_the_view():
    # Walks towards +y at 1 m/s from the table's edge on the seen side and leaves the image.
    t, states = _run(_stats(1.0), (0.0, -0.4), duration=1.5, velocity=(0.0, 1.0), max_age=3)
    scenario = load_scenario("one_camera")
    K, X_WC = robot_model(scenario).camera_poses[scenario.camera.name]
    head = np.column_stack([np.zeros_like(t), -0.4 + t, np.full_like(t, 1.75 - 0.11)])
    depth = X_WC.inverse().multiply(head.T)[2]
    visible, _ = head_visibility(
        project_points(K, X_WC, head),
        525.0 * 0.11 / depth,
        width=640,
        height=480,
        border_px=[8, 8, 4, 4],
    )
    last_seen = t[visible > 0].max()
    # A log sample at t shows the state after the update of the previous capture, t - PERIOD.
    updated = t - PERIOD
    present = states[:, 0, 3] > 0.5
    # Reported (coasting) for exactly 3 more frames after the last frame the head was visible,
    # on a constant-velocity prediction that keeps up with the walker.
    assert updated[present].max() == pytest.approx(last_seen + 3 * PERIOD)
    coasting = present & (updated > last_seen + 1e-9)
    assert coasting.sum() == 3
    np.testing.assert_allclose(states[coasting, 0, 1], -0.4 + updated[coasting], atol=1e-9)


def test_errors_follow_the_statistics_and_the_seed_replays_them():
    stats = _stats(1.0, sigma=0.02, bias=(0.01, -0.005))
    _, a = _run(stats, IN_VIEW, duration=3.0, seed=1)
    _, b = _run(stats, IN_VIEW, duration=3.0, seed=1)
    _, c = _run(stats, IN_VIEW, duration=3.0, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    err = a[a[:, 0, 3] > 0.5, 0, :2] - np.array(IN_VIEW)
    assert err.mean(axis=0) == pytest.approx([0.01, -0.005], abs=0.006)
    assert err.std(axis=0) == pytest.approx([0.02, 0.02], rel=0.3)


def _record(true_uv, detected, track_xy=None, true_xy=(0.0, 0.0)):
    true_uv = np.array([true_uv], dtype=float)
    detections = np.array([[*true_uv[0], 0.9]]) if detected else np.zeros((0, 3))
    tracks = np.zeros((0, 2)) if track_xy is None else np.array([track_xy], dtype=float)
    return FrameRecord(
        time=0.0,
        true_xy=np.array([true_xy], dtype=float),
        true_zone=["red"],
        in_view=np.array([True]),
        true_uv=true_uv,
        visible_fraction=np.array([1.0]),
        radius_px=np.array([20.0]),
        detections=detections,
        track_ids=np.arange(len(tracks)),
        track_xy=tracks,
        track_zone=["red"] * len(tracks),
        track_predicted=np.zeros(len(tracks), dtype=bool),
    )


def test_the_fit_counts_detections_per_bin_and_measures_the_error():
    centre, edge = (320.0, 240.0), (15.0, 240.0)  # fully visible, deep / 7 px from the edge
    records = [_record(centre, k % 10 != 0, track_xy=(0.01, 0.0)) for k in range(100)]
    records += [_record(edge, k % 2 == 0) for k in range(40)]
    stats = fit_surrogate([records], width=640, height=480, border_px=[8, 8, 4, 4])
    visible, border = head_visibility(
        np.array([centre, edge]),
        np.array([20.0, 20.0]),
        width=640,
        height=480,
        border_px=[8, 8, 4, 4],
    )
    p_centre, p_edge = stats.probability(visible, border)
    assert p_centre == pytest.approx((90 + 0.5) / 101)
    assert p_edge == pytest.approx((20 + 0.5) / 41)
    assert stats.horizontal_bias_m == pytest.approx((0.01, 0.0))
    assert stats.frames == 140 and stats.heads == 140
    # These records carry no heights: the height error is not measured, and the file says so.
    assert stats.height_bias_m == 0.0 and stats.height_sigma_m == 0.0
    assert "height error not measured" in stats.source


def test_the_fit_measures_the_height_error_where_records_carry_heights():
    rng = np.random.default_rng(5)
    records = []
    for k in range(200):
        record = _record((320.0, 240.0), True, track_xy=(0.0, 0.0))
        error = 0.02 + 0.01 * rng.standard_normal()
        record.true_height = np.array([1.75])
        record.track_height = np.array([1.75 + error])
        if k % 4 == 0:  # coasting tracks say nothing about the error
            record.track_predicted = np.array([True])
            record.track_height = np.array([9.0])
        records.append(record)
    stats = fit_surrogate([records], width=640, height=480, border_px=[8, 8, 4, 4])
    assert stats.height_bias_m == pytest.approx(0.02, abs=0.002)
    assert stats.height_sigma_m == pytest.approx(0.01, rel=0.15)
    assert "not measured" not in stats.source


def test_the_cell_runs_with_the_shipped_surrogate_and_stops_in_red():
    scenario = load_scenario(
        "one_operator", scenario_text="{perception: surrogate, cameras: [], duration: 8}"
    )
    log = simulate(scenario=scenario)
    assert (log.seen_states[:, :, 3] > 0.5).any()
    assert log.stop_count >= 1
    red = log.closest[:, 1] == 2
    assert red.any() and np.all(log.protective_stop[red] == 1.0)


def test_probability_of_a_few_heads_equals_the_array_lookup():
    from barrierless.models import MODELS_DIR

    rng = np.random.default_rng(2)
    for name in (
        "perception_surrogate.json",
        "perception_surrogate_heldout.json",
        "perception_surrogate_heldout_noise.json",
    ):
        stats = SurrogateStatistics.load(MODELS_DIR / name)
        edges_v, edges_b = list(stats.visibility_edges), list(stats.border_edges_px)
        # Random values, the bin edges themselves, beyond both ends, and NaN.
        special_v = [*edges_v, -0.5, 0.0, 1.5, np.nan]
        special_b = [*edges_b, -3.0, 0.0, 1e6, np.nan]
        for _ in range(400):
            n = int(rng.integers(1, 5))
            visibility = np.where(
                rng.random(n) < 0.5, rng.uniform(-0.2, 1.2, n), rng.choice(special_v, n)
            )
            border = np.where(
                rng.random(n) < 0.5, rng.uniform(-5.0, 400.0, n), rng.choice(special_b, n)
            )
            want = stats.probability(visibility, border)
            got = np.array(stats.probability_of(visibility.tolist(), border.tolist()))
            assert got.tobytes() == want.tobytes(), (visibility, border, got, want)


def test_the_shipped_statistics_load_and_the_heldout_ones_err_more():
    """The two shipped fits: the rendered chain on the training family's operators, and on the
    held-out family's mesh people (a fit of measured errors, heights included, with a constant
    offset per person). Both see a fully visible head; the held-out fit errs more."""
    from barrierless.models import MODELS_DIR

    training = SurrogateStatistics.load(MODELS_DIR / "perception_surrogate.json")
    heldout = SurrogateStatistics.load(MODELS_DIR / "perception_surrogate_heldout.json")
    # A fully visible head far from the depth edge.
    p_training = training.probability(np.array([1.0]), np.array([200.0]))[0]
    p_heldout = heldout.probability(np.array([1.0]), np.array([200.0]))[0]
    assert p_training > 0.99 and p_heldout > 0.99, (p_training, p_heldout)
    assert heldout.height_sigma_m > 0 and "not measured" not in heldout.source
    total = np.add(heldout.horizontal_covariance_m2, heldout.horizontal_offset_covariance_m2)
    assert (np.sqrt(np.diag(total)) > np.sqrt(np.diag(training.horizontal_covariance_m2))).all()
    # Most of the held-out error is the person's constant offset (hair, headwear).
    offset = np.sqrt(np.diag(heldout.horizontal_offset_covariance_m2))
    assert (offset > np.sqrt(np.diag(heldout.horizontal_covariance_m2))).all()


def test_the_heldout_noise_fit_sees_fewer_cut_heads_and_the_same_people():
    """The fit through the held-out family's own depth errors (the same recordings' walks and
    bodies as the held-out fit): a head cut by the image border (a quarter to three quarters
    visible) is found less often, a whole head as often, and the people's constant offsets
    are the same within 10 %."""
    from barrierless.models import MODELS_DIR

    heldout = SurrogateStatistics.load(MODELS_DIR / "perception_surrogate_heldout.json")
    noise = SurrogateStatistics.load(MODELS_DIR / "perception_surrogate_heldout_noise.json")
    assert "heldout_noise" in noise.source and noise.frames == heldout.frames
    cut = np.array([0.3, 0.6]), np.array([5.0, 5.0])  # a cut head lies at the edge
    assert (noise.probability(*cut) < heldout.probability(*cut)).all()
    whole = np.array([1.0]), np.array([200.0])
    assert noise.probability(*whole)[0] > 0.99
    np.testing.assert_allclose(
        np.diag(noise.horizontal_offset_covariance_m2),
        np.diag(heldout.horizontal_offset_covariance_m2),
        rtol=0.1,
    )


def _reference_update(system, context):
    """The frame update as first written (numpy rows): the reference for the float version.

    Returns (tracks, operator_states) after the frame at ``context``'s time.
    """
    from barrierless.systems import perception_surrogate as module

    seed, n = system.get_seed(context), system._n
    frame = int(round((context.get_time() - system._offset) / system._period))
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, max(frame, 0)])))
    truth = system.get_input_port().Eval(context).reshape(n, 4)
    tracks = context.get_discrete_state(system._tracks_index).value().reshape(n, -1).copy()
    detected = system._detected(truth, rng)
    noise = rng.standard_normal((n, 3))
    used = {int(s) for s in tracks[:, module._SLOT] if s >= 0}
    out = np.zeros(4 * system._slots)
    X, Y, VX, VY = module._X, module._Y, module._VX, module._VY
    for i, track in enumerate(tracks):
        if detected[i]:
            xy = truth[i, :2] + system._horizontal_bias + system._cov_chol @ noise[i, :2]
            offsets = module.person_offsets(system._stats, seed, n)
            if offsets is not None:  # the person's constant part, drawn from the seed
                xy = xy + offsets[i]
            if track[module._HAS_XY] and track[module._MISSES] == 0:
                track[VX : VY + 1] = (xy - track[X : Y + 1]) / system._period
            track[X : Y + 1] = xy
            track[module._HAS_XY], track[module._MISSES] = 1.0, 0.0
            track[module._HITS] += 1.0
            track[module._HEIGHT] = float(
                truth[i, 2]
                + system._stats.height_bias_m
                + system._stats.height_sigma_m * noise[i, 2]
            )
        elif track[module._HAS_XY]:
            track[module._MISSES] += 1.0
            track[X : Y + 1] = track[X : Y + 1] + track[VX : VY + 1] * system._period
            if track[module._MISSES] > system._max_age:
                track[:] = module._NEW_TRACK
        reported = bool(track[module._HAS_XY]) and track[module._HITS] >= system._min_hits
        slot = int(track[module._SLOT])
        if reported and slot < 0:
            free = [s for s in range(system._slots) if s not in used]
            if free:
                slot = free[0]
                track[module._SLOT] = slot
                used.add(slot)
        if not reported and slot >= 0:
            used.discard(slot)
            slot = -1
            track[module._SLOT] = slot
        if reported and slot >= 0:
            out[4 * slot : 4 * slot + 4] = [track[X], track[Y], track[module._HEIGHT], 1.0]
    return tracks.ravel(), out


def test_the_frame_update_equals_the_numpy_reference_bit_for_bit():
    """Three walkers in and out of view (coasting, dropped, re-acquired, more tracks than
    slots), the shipped statistics with their errors: every frame's tracks and output equal
    the reference's exactly."""
    from barrierless.models import MODELS_DIR

    system = _default_camera_surrogate(
        SurrogateStatistics.load(MODELS_DIR / "perception_surrogate_heldout.json"),
        num_operators=3,
        max_operators=2,
        min_hits=2,
        max_age=3,
        offset=0.01,
        seed=5,
    )
    context = system.CreateDefaultContext()
    rng = np.random.default_rng(4)
    xy = np.array([[0.25, -0.68], [0.0, -0.4], [0.8, -1.5]])
    reported = 0
    for frame in range(400):
        xy += rng.normal(scale=0.08, size=xy.shape)  # wanders in and out of the image
        xy = np.clip(xy, [-2.5, -2.5], [2.5, 2.5])
        present = (rng.random(3) > 0.05).astype(float)
        truth = np.column_stack([xy, rng.uniform(1.5, 1.95, 3), present]).ravel()
        context.SetTime(0.01 + frame * PERIOD)
        system.get_input_port().FixValue(context, truth)
        expected_tracks, expected_out = _reference_update(system, context)
        update = context.Clone()
        system._Update(context, update.get_mutable_state())
        tracks = update.get_discrete_state(system._tracks_index).value()
        out = update.get_discrete_state(system._states_index).value()
        np.testing.assert_array_equal(tracks, expected_tracks, err_msg=f"frame {frame}")
        np.testing.assert_array_equal(out, expected_out, err_msg=f"frame {frame}")
        reported += int(out[3] > 0.5) + int(out[7] > 0.5)
        context.SetDiscreteState(system._tracks_index, tracks)
        context.SetDiscreteState(system._states_index, out)
    assert 100 < reported < 700  # seen often, not always: the paths through the logic are run


def test_head_visibility_equals_the_point_by_point_count():
    """Discs inside, outside, straddling an edge, touching it exactly, behind the camera (nan)
    and degenerate: the shortcut for whole discs gives the grid's counts exactly."""
    rng = np.random.default_rng(8)
    size = dict(width=640, height=480, border_px=[8, 8, 4, 4])
    uv = np.column_stack([rng.uniform(-100, 740, 3000), rng.uniform(-100, 580, 3000)])
    radius = rng.uniform(0.0, 80.0, 3000)
    # Exactly touching each edge from inside and from outside, and a few non-finite ones.
    touching = np.array([[8.0 + 20, 200], [631.0 - 20, 200], [300, 4.0 + 20], [300, 475.0 - 20]])
    uv = np.vstack([uv, touching, touching + [[-40, 0], [40, 0], [0, -40], [0, 40]]])
    uv = np.vstack([uv, [[np.nan, np.nan], [100.0, 100.0], [100.0, 100.0]]])
    radius = np.concatenate([radius, np.full(8, 20.0), [10.0, 1e9, 0.0]])
    visible, border = head_visibility(uv, radius, **size)
    reference, reference_border = head_visibility_by_grid(uv, radius, **size)
    np.testing.assert_array_equal(visible, reference)
    np.testing.assert_array_equal(border, reference_border)
    assert (visible == 1.0).sum() > 100 and (visible == 0.0).sum() > 100
    assert ((visible > 0) & (visible < 1)).sum() > 100
    assert head_visibility(np.zeros((0, 2)), np.zeros(0), **size)[0].shape == (0,)


def test_surrogate_and_rendered_agree_on_a_small_batch():
    """Issue 9's check, in small (benchmarks/compare_surrogate.py runs 16): walkers straight at
    the table from the side the default camera sees, each trial run with the rendered chain and
    with the surrogate, the same seed: the same stops, the least separations within 2 cm (the
    surrogate's horizontal error is millimetres; a stop a frame apart moves the arm by about
    a centimetre)."""
    from barrierless.diagrams.cell import build_cell
    from barrierless.diagrams.simulate import TrialRunner
    from barrierless.scenario import Operator, PathPoint

    walkers = []
    for k, (bearing, speed) in enumerate([(-115.0, 1.6), (-70.0, 1.3)]):
        direction = np.array([np.cos(np.radians(bearing)), np.sin(np.radians(bearing))])
        walkers.append(
            Operator(
                name=f"walker_{k}",
                height=1.75,
                body_radius=0.22,
                start_time=0.3,
                path=[
                    PathPoint(xy=(2.2 * direction).tolist(), speed=speed),
                    PathPoint(xy=(0.72 * direction).tolist(), pause=3.0),
                ],
            )
        )
    results = {}
    for perception in ("rendered", "surrogate"):
        scenario = load_scenario(
            "one_camera", scenario_text=f"{{perception: {perception}, duration: 2.5}}"
        )
        runner = TrialRunner(build_cell(dataclasses.replace(scenario, operators=walkers[:1])))
        logs = [runner.run(operators=[w], seed=1000 + k) for k, w in enumerate(walkers)]
        results[perception] = [(log.min_separation, log.stop_count) for log in logs]
    for (rendered, rendered_stops), (surrogate, surrogate_stops) in zip(
        results["rendered"], results["surrogate"], strict=True
    ):
        assert rendered_stops == surrogate_stops >= 1
        assert abs(rendered - surrogate) < 0.02, results


def test_the_fit_splits_the_error_into_a_constant_offset_per_person_and_frame_noise():
    """Six people (recordings of one operator each) with constant offsets of +-1 cm and 1 mm of
    frame-to-frame noise: the offsets' covariance and the frame noise come apart."""
    rng = np.random.default_rng(3)
    offsets = [(0.01, 0.0), (-0.01, 0.0), (0.0, 0.01), (0.0, -0.01), (0.01, 0.01), (-0.01, -0.01)]
    recordings = [
        [
            _record((320.0, 240.0), True, track_xy=np.add(o, 0.001 * rng.standard_normal(2)))
            for _ in range(300)
        ]
        for o in offsets
    ]
    stats = fit_surrogate(recordings, width=640, height=480, border_px=[8, 8, 4, 4])
    frame = np.asarray(stats.horizontal_covariance_m2)
    between = np.asarray(stats.horizontal_offset_covariance_m2)
    np.testing.assert_allclose(np.sqrt(np.diag(frame)), [0.001, 0.001], rtol=0.1)
    np.testing.assert_allclose(between, np.cov(np.array(offsets).T), atol=2e-6)
    # Round trip through JSON; a file from before the split loads with no offsets.
    assert SurrogateStatistics.from_json(stats.to_json()) == stats
    old = json.loads(stats.to_json())
    del old["horizontal_offset_covariance_m2"]
    assert not np.any(
        SurrogateStatistics.from_json(json.dumps(old)).horizontal_offset_covariance_m2
    )


def test_a_persons_offset_holds_for_the_whole_trial_and_comes_from_the_seed():
    stats = dataclasses.replace(
        _stats(1.0), horizontal_offset_covariance_m2=((1e-4, 0.0), (0.0, 1e-4))
    )
    _, a = _run(stats, IN_VIEW, duration=1.0, seed=1)
    _, b = _run(stats, IN_VIEW, duration=1.0, seed=1)
    _, c = _run(stats, IN_VIEW, duration=1.0, seed=2)
    np.testing.assert_array_equal(a, b)
    seen = a[:, 0, 3] > 0.5
    error = a[seen, 0, :2] - np.array(IN_VIEW)
    # No frame noise in these statistics (but the 1e-9 m of the Cholesky guard): the same
    # offset in every frame, about a centimetre.
    np.testing.assert_allclose(error, np.tile(error[0], (len(error), 1)), atol=1e-7)
    assert 1e-4 < np.linalg.norm(error[0]) < 0.05
    assert not np.allclose(c[c[:, 0, 3] > 0.5, 0, :2] - np.array(IN_VIEW), error[0])
