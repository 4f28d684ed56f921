"""The Monte-Carlo sampler: trials from (seed, index) alone, nobody walks through the table."""

import dataclasses

import numpy as np
import pytest

from barrierless.scenario_loading import load_scenario
from barrierless.verification.sampler import (
    APPROACH,
    RANDOM_WALK,
    distance_to_rectangle,
    draw_bearing_deg,
    keep_out_footprint,
    sample_trial,
    short_trial_warning,
    table_footprint,
    trial_seed_sequence,
    walk_until_contact,
)

BASE = np.zeros(2)


def _scenario(text=""):
    return load_scenario("one_operator", scenario_text=text)


def test_the_table_footprint_comes_from_the_model_and_a_scenario_field_replaces_it():
    assert table_footprint() == pytest.approx((-0.6, 0.6, -0.4, 0.4))
    assert keep_out_footprint(_scenario()) == pytest.approx((-0.6, 0.6, -0.4, 0.4))
    custom = _scenario("{verification: {keep_out: [-1, 1, -1, 1]}}")
    assert keep_out_footprint(custom) == (-1.0, 1.0, -1.0, 1.0)


def test_a_body_walking_at_the_table_stops_where_it_meets_it():
    rect = (-0.6, 0.6, -0.4, 0.4)
    stop, hit = walk_until_contact(np.array([0.0, -2.0]), BASE, rect, 0.2)
    assert hit
    np.testing.assert_allclose(stop, [0.0, -0.6], atol=1e-5)
    # Toward a corner: the body's surface touches the corner.
    stop, hit = walk_until_contact(np.array([2.0, -2.0]), BASE, rect, 0.25)
    assert hit and distance_to_rectangle(stop, rect) == pytest.approx(0.25, abs=1e-5)
    # A leg that misses the table is walked whole.
    end, hit = walk_until_contact(np.array([-2.0, -1.0]), np.array([2.0, -1.0]), rect, 0.25)
    assert not hit
    np.testing.assert_array_equal(end, [2.0, -1.0])


def test_a_body_walking_at_a_fence_stops_where_it_meets_it():
    from barrierless.guards import distance_to_segments

    rect = (-0.6, 0.6, -0.4, 0.4)
    fenced = load_scenario("fenced_cell")
    # From +y toward the base: the outer fence's side at y = 1.6 stops him first.
    stop, hit = walk_until_contact(np.array([0.3, 2.6]), BASE, rect, 0.2, fenced.guards)
    assert hit
    np.testing.assert_allclose(stop, [0.3 * 1.8 / 2.6, 1.8], atol=1e-5)
    assert distance_to_segments(stop[None], fenced.guards)[0] == pytest.approx(0.2, abs=1e-5)
    # Through the corridor's opening (-y) he reaches the table, as without fences.
    stop, hit = walk_until_contact(np.array([0.0, -2.6]), BASE, rect, 0.2, fenced.guards)
    assert hit
    np.testing.assert_allclose(stop, [0.0, -0.6], atol=1e-5)


def test_no_drawn_walker_of_a_fenced_cell_walks_through_a_fence():
    """fenced_cell's trials (approaches from all 360 degrees, random walks): every one is a
    valid scenario (the validator refuses a path through a guard), some approaches end at a
    fence and some reach the table through the corridor."""
    from barrierless.guards import distance_to_segments
    from barrierless.scenario_loading import validate_scenario

    scenario = load_scenario("fenced_cell")
    rect = keep_out_footprint(scenario)
    at_fence = at_table = 0
    for index in range(200):
        trial = sample_trial(scenario, seed=5, index=index, routine_period=6.0, p_base_xy=BASE)
        validate_scenario(dataclasses.replace(scenario, operators=trial.operators))
        for walker, operator in zip(trial.walkers, trial.operators, strict=True):
            if walker["kind"] != APPROACH:
                continue
            stop, radius = np.array([walker["stop_xy"]]), operator.body_radius
            at_fence += bool(distance_to_segments(stop, scenario.guards)[0] < radius + 1e-5)
            at_table += bool(distance_to_rectangle(stop[0], rect) < radius + 1e-5)
    assert at_fence > 50 and at_table > 0, (at_fence, at_table)


def test_trial_seed_sequences_are_the_spawned_children_of_the_run_seed():
    children = np.random.SeedSequence(42).spawn(5)
    for index in (0, 4):
        np.testing.assert_array_equal(
            trial_seed_sequence(42, index).generate_state(4), children[index].generate_state(4)
        )


def test_a_trial_is_drawn_from_seed_and_index_alone():
    scenario = _scenario()
    a = sample_trial(scenario, seed=7, index=3, routine_period=5.0, p_base_xy=BASE)
    _ = [
        sample_trial(scenario, seed=7, index=i, routine_period=5.0, p_base_xy=BASE)
        for i in range(5)
    ]
    b = sample_trial(scenario, seed=7, index=3, routine_period=5.0, p_base_xy=BASE)
    assert a == b
    c = sample_trial(scenario, seed=7, index=4, routine_period=5.0, p_base_xy=BASE)
    d = sample_trial(scenario, seed=8, index=3, routine_period=5.0, p_base_xy=BASE)
    assert a.operators != c.operators and a.operators != d.operators


def test_approaches_come_from_the_allowed_bearings_at_the_iso_speed_and_stop_at_the_table():
    scenario = _scenario(
        "{verification: {approach_fraction: 1.0, bearings_deg: [[-120, -60], [30, 40]], "
        "operators_min: 3, operators_max: 3}}"
    )
    rect = keep_out_footprint(scenario)
    bearings = []
    for index in range(40):
        trial = sample_trial(scenario, seed=1, index=index, routine_period=4.0, p_base_xy=BASE)
        assert len(trial.operators) == 3
        for op, walker in zip(trial.operators, trial.walkers, strict=True):
            assert walker["kind"] == APPROACH
            assert 0.0 <= op.start_time < 4.0
            assert walker["phase"] == pytest.approx(op.start_time / 4.0)
            assert op.path[0].speed == 1.6
            assert 1.5 <= op.height <= 1.95
            start, stop = np.array(op.path[0].xy), np.array(op.path[1].xy)
            assert np.linalg.norm(start) == pytest.approx(2.6)
            assert distance_to_rectangle(stop, rect) == pytest.approx(op.body_radius, abs=1e-5)
            bearing = np.degrees(np.arctan2(start[1], start[0]))
            assert bearing == pytest.approx(walker["bearing_deg"])
            bearings.append(bearing)
    bearings = np.array(bearings)
    assert np.all(((-120 <= bearings) & (bearings <= -60)) | ((30 <= bearings) & (bearings <= 40)))
    assert (bearings > 0).any() and (bearings < 0).any()


def test_random_walks_turn_and_pause_but_never_enter_the_table():
    scenario = _scenario("{verification: {approach_fraction: 0.0, operators_max: 3}}")
    rect = keep_out_footprint(scenario)
    legs = 0
    for index in range(30):
        trial = sample_trial(scenario, seed=2, index=index, routine_period=4.0, p_base_xy=BASE)
        for op, walker in zip(trial.operators, trial.walkers, strict=True):
            assert walker["kind"] == RANDOM_WALK
            points = np.array([p.xy for p in op.path])
            for a, b in zip(points[:-1], points[1:], strict=True):
                s = np.linspace(0, 1, 200)[:, None]
                clearance = distance_to_rectangle(a + s * (b - a), rect)
                assert clearance.min() >= op.body_radius - 1e-5
                legs += 1
    assert legs > 30


def test_every_walker_enters_from_outside_the_protective_area():
    """Nobody appears next to the moving arm: approaches and random walks alike start at
    start_distance from the base axis (random walks from the allowed bearings too)."""
    scenario = _scenario(
        "{verification: {approach_fraction: 0.3, operators_max: 3, bearings_deg: [[-180, 0]]}}"
    )
    kinds = set()
    for index in range(40):
        trial = sample_trial(scenario, seed=5, index=index, routine_period=4.0, p_base_xy=BASE)
        for op, walker in zip(trial.operators, trial.walkers, strict=True):
            kinds.add(walker["kind"])
            first = np.array(op.path[0].xy)
            assert np.hypot(*(first - BASE)) == pytest.approx(2.6, abs=0.02), (walker, first)
            assert first[1] <= 1e-9, (walker, first)  # from the allowed -y half
    assert kinds == {APPROACH, RANDOM_WALK}


def test_bearings_are_uniform_over_the_allowed_intervals():
    rng = np.random.default_rng(0)
    draws = np.array([draw_bearing_deg(rng, [[0, 10], [90, 120]]) for _ in range(4000)])
    inside_first = ((0 <= draws) & (draws <= 10)).mean()
    assert inside_first == pytest.approx(10 / 40, abs=0.03)
    assert np.all(((0 <= draws) & (draws <= 10)) | ((90 <= draws) & (draws <= 120)))
    full = np.array([draw_bearing_deg(rng, []) for _ in range(2000)])
    assert full.min() < -170 and full.max() > 170


def test_bad_verification_fields_are_refused_with_file_field_and_value():
    with pytest.raises(ValueError, match=r"verification\.operators_max=\[2, 1\]"):
        _scenario("{verification: {operators_min: 2, operators_max: 1}}")
    with pytest.raises(ValueError, match=r"verification\.keep_out=\[1\.0, 0\.0, 0\.0, 1\.0\]"):
        _scenario("{verification: {keep_out: [1, 0, 0, 1]}}")
    with pytest.raises(ValueError, match=r"verification\.approch_speed=2: unknown field"):
        _scenario("{verification: {approch_speed: 2}}")
    assert dataclasses.asdict(_scenario().verification)["approach_speed"] == 1.6


def test_crouching_walkers_crouch_at_their_long_stops_and_walk_as_the_others():
    plain = _scenario("{verification: {operators_max: 3}}")
    text = "{verification: {operators_max: 3, crouching: {probability: %s}}}"
    tops, stops, crouched = [], 0, 0
    for index in range(60):
        draw = dict(seed=3, index=index, routine_period=5.0, p_base_xy=BASE)
        walked = sample_trial(plain, **draw).operators[-1]
        always = sample_trial(_scenario(text % 1.0), **draw).operators[-1]
        half = sample_trial(_scenario(text % 0.5), **draw)
        # The crouches are drawn from their own stream: the same walks, only crouching.
        for op in (always, half.operators[-1]):
            assert [(p.xy, p.speed, p.pause) for p in op.path] == [
                (p.xy, p.speed, p.pause) for p in walked.path
            ]
            assert (op.height, op.body_radius, op.start_time) == (
                walked.height,
                walked.body_radius,
                walked.start_time,
            )
        for p in always.path:
            assert (p.crouch is not None) == (p.pause >= 1.0)
            if p.crouch is not None:
                tops.append(always.height - p.crouch)
        stops += sum(p.pause >= 1.0 for p in walked.path)
        crouched += sum(p.crouch is not None for p in half.operators[-1].path)
        assert half.walkers[-1]["crouch_tops_m"] == [
            pytest.approx(half.operators[-1].height - p.crouch)
            for p in half.operators[-1].path
            if p.crouch is not None
        ]
    assert stops > 30 and 0.3 < crouched / stops < 0.7
    assert 1.0 <= min(tops) and max(tops) <= 1.3 and np.ptp(tops) > 0.2
    with pytest.raises(ValueError, match=r"verification\.crouching\.top_range=\[0\.5, 1\.3\]"):
        _scenario("{verification: {crouching: {top_range: [0.5, 1.3]}}}")
    with pytest.raises(ValueError, match=r"verification\.crouching\.probability=2\.0"):
        _scenario("{verification: {crouching: {probability: 2}}}")


def test_trials_too_short_for_any_walker_to_reach_red_are_called_so():
    scenario = _scenario()  # enters 2.6 m from the base at 1.6 m/s, S_a 0.799 m: 1.13 s
    warning = short_trial_warning(scenario, 1.0)
    assert warning.startswith("TRIALS TOO SHORT") and "1.13 s" in warning
    assert short_trial_warning(scenario, 1.2) == ""
    near = _scenario("{verification: {start_distance: 0.7}}")  # enters inside red already
    assert short_trial_warning(near, 0.01) == ""
    # A random walker faster than the approach speed reaches red sooner: 1.8 m at 3 m/s.
    fast = _scenario("{verification: {walk_speed_range: [0.5, 3.0]}}")
    assert short_trial_warning(fast, 0.5) and short_trial_warning(fast, 0.61) == ""
