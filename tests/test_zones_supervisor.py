"""ZoneClassifier at its boundaries and the static-mode supervisor table."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from barrierless.ssm import compute_ssm
from barrierless.systems.supervisor import ModeSupervisor, static_mode_speed_scale
from barrierless.systems.zones import NO_OPERATOR_DISTANCE, Zone, ZoneClassifier
from barrierless.zone_names import classify_distances

SSM = compute_ssm(
    human_speed=1.6,
    robot_speed=0.5,
    reaction_time=0.0283,
    stop_time=0.4,
    clearance=0.75,
    robot_reach=0.6628,
)
S_a, S_b = SSM.S_a_m, SSM.S_b_m
EPS = 1e-9


def test_classify_boundaries_follow_the_paper_table():
    d = np.array([0.0, S_a - EPS, S_a, S_a + EPS, S_b - EPS, S_b, S_b + EPS, 10.0, np.nan])
    expected = [
        Zone.RED,
        Zone.RED,
        Zone.RED,
        Zone.YELLOW,
        Zone.YELLOW,
        Zone.YELLOW,
        Zone.GREEN,
        Zone.GREEN,
        Zone.NONE,
    ]
    assert classify_distances(d, S_a=S_a, S_b=S_b).tolist() == [int(z) for z in expected]


def _classifier_outputs(states, p_base=(0.1, -0.2)):
    n = len(states)
    classifier = ZoneClassifier(num_slots=n, p_WBase_xy=p_base, S_a=S_a, S_b=S_b)
    context = classifier.CreateDefaultContext()
    classifier.GetInputPort("operator_states").FixValue(
        context, np.asarray(states, float).reshape(-1)
    )
    return (
        classifier.GetOutputPort("zones").Eval(context),
        classifier.GetOutputPort("distances").Eval(context),
        classifier.GetOutputPort("closest").Eval(context),
    )


def _numpy_reference(states, p_base):
    """The classifier's outputs by numpy (its former implementation, the reference)."""
    states = np.asarray(states, float).reshape(-1, 4)
    d = np.linalg.norm(states[:, 0:2] - np.asarray(p_base), axis=1)
    d[~np.isfinite(d)] = 0.0
    d[states[:, 3] < 0.5] = np.nan
    zones = classify_distances(d, S_a=S_a, S_b=S_b)
    distances = np.where(np.isnan(d), NO_OPERATOR_DISTANCE, d)
    if np.all(np.isnan(d)):
        return zones, distances, [NO_OPERATOR_DISTANCE, float(Zone.GREEN), -1.0]
    i = int(np.nanargmin(d))
    return zones, distances, [d[i], classify_distances(d[i : i + 1], S_a=S_a, S_b=S_b)[0], i]


def test_classifier_equals_the_numpy_reference_bit_for_bit():
    rng = np.random.default_rng(4)
    p_base = (0.1234567, -0.2345678)
    special = [np.nan, np.inf, -np.inf, 0.1234567, S_a, S_b]
    for _ in range(300):
        n = int(rng.integers(1, 5))
        states = rng.uniform(-3.0, 3.0, (n, 4))
        states[:, 3] = rng.choice([0.0, 1.0, 0.49, 0.5, np.nan], n)
        for i in range(n):
            if rng.random() < 0.2:
                states[i, int(rng.integers(2))] = rng.choice(special)
        if rng.random() < 0.2:
            states[-1] = states[0]  # a tie for the closest
        got = [np.asarray(v) for v in _classifier_outputs(states, p_base)]
        want = [np.asarray(v, float) for v in _numpy_reference(states, p_base)]
        for g, w in zip(got, want, strict=True):
            assert g.tobytes() == w.tobytes(), (states, got, want)


def test_classifier_measures_from_the_base_horizontally():
    base = np.array([0.1, -0.2])
    direction = np.array([0.6, 0.8])
    states = [
        [*(base + direction * (S_a + 1e-6)), 1.9, 1.0],  # just yellow, tall operator
        [*(base + direction * S_b), 1.5, 1.0],  # yellow on the boundary
        [*(base - direction * (S_a - 1e-6)), 1.7, 1.0],  # just red
        [0.0, 0.0, 0.0, 0.0],  # empty slot
    ]
    zones, distances, closest = _classifier_outputs(states, base)
    assert zones.tolist() == [Zone.YELLOW, Zone.YELLOW, Zone.RED, Zone.NONE]
    np.testing.assert_allclose(distances[:3], [S_a + 1e-6, S_b, S_a - 1e-6], atol=1e-12)
    assert np.isinf(distances[3])
    assert closest.tolist() == pytest.approx([S_a - 1e-6, Zone.RED, 2])


def test_classifier_reads_x_y_and_present_only():
    """The slot layout (x, y, height, present): the height never moves the zone, and the present
    flag alone empties a slot, even one standing at the base."""
    base = np.array([0.1, -0.2])
    at_base = [*base, 1.75, 0.0]
    red = [*(base + [0.0, 0.5]), 0.0, 1.0]
    red_tall = [*(base + [0.0, 0.5]), 2.5, 1.0]
    states = np.array([at_base, red, red_tall])
    zones, distances, closest = _classifier_outputs(states, base)
    assert zones.tolist() == [Zone.NONE, Zone.RED, Zone.RED]
    np.testing.assert_allclose(distances, [np.inf, 0.5, 0.5], atol=1e-12)
    assert closest.tolist() == pytest.approx([0.5, Zone.RED, 1])


def test_classifier_empty_cell_is_green():
    _, _, closest = _classifier_outputs([[0.0, 0.0, 0.0, 0.0]])
    assert np.isinf(closest[0]) and closest[1] == Zone.GREEN and closest[2] == -1


def test_classifier_present_operator_with_nan_position_is_not_an_empty_cell():
    zones, _, closest = _classifier_outputs([[np.nan, np.nan, 1.75, 1.0]])
    assert zones.tolist() == [Zone.RED]
    assert closest[1] == Zone.RED


def test_classifier_rejects_bad_boundaries():
    with pytest.raises(ValueError, match="S_a"):
        ZoneClassifier(num_slots=1, p_WBase_xy=[0, 0], S_a=1.0, S_b=1.0)


def test_static_table():
    assert static_mode_speed_scale(Zone.GREEN, green=1.0, yellow=0.5) == 1.0
    assert static_mode_speed_scale(Zone.YELLOW, green=1.0, yellow=0.5) == 0.5
    assert static_mode_speed_scale(Zone.RED, green=1.0, yellow=0.5) == 0.0
    assert static_mode_speed_scale(Zone.NONE, green=0.8, yellow=0.5) == 0.8


def test_supervisor_follows_zone_and_counts_stops():
    period = 0.008
    supervisor = ModeSupervisor(update_period=period, green_scale=1.0, yellow_scale=0.5)
    simulator = Simulator(supervisor)
    context = simulator.get_mutable_context()
    port = supervisor.GetInputPort("closest")
    history = []
    for zone in [Zone.GREEN, Zone.YELLOW, Zone.RED, Zone.RED, Zone.YELLOW, Zone.RED, Zone.GREEN]:
        port.FixValue(context, [1.0, float(zone), 0.0])
        simulator.AdvanceTo(context.get_time() + 3 * period)
        history.append(
            (
                supervisor.GetOutputPort("speed_scale").Eval(context)[0],
                supervisor.GetOutputPort("protective_stop").Eval(context)[0],
                supervisor.GetOutputPort("stop_count").Eval(context)[0],
            )
        )
    assert history == [
        (1.0, 0.0, 0.0),
        (0.5, 0.0, 0.0),
        (0.0, 1.0, 1.0),
        (0.0, 1.0, 1.0),
        (0.5, 0.0, 1.0),
        (0.0, 1.0, 2.0),
        (1.0, 0.0, 2.0),
    ]


def _expected_supervisor(zones, *, green, yellow):
    """The static table and the stop latch, tick by tick, written out as the reference."""
    scale_of = {Zone.NONE: green, Zone.GREEN: green, Zone.YELLOW: yellow, Zone.RED: 0.0}
    expected, count, was_red = [], 0, False
    for zone in zones:
        is_red = zone == Zone.RED
        count += is_red and not was_red
        was_red = is_red
        expected.append((scale_of[zone], float(is_red), float(count)))
    return expected


def _run_supervisor(closest_per_tick, *, period=0.008, green=0.8, yellow=0.3):
    """Feeds one `closest` value per update tick; returns the outputs half a tick later."""
    supervisor = ModeSupervisor(update_period=period, green_scale=green, yellow_scale=yellow)
    simulator = Simulator(supervisor)
    context = simulator.get_mutable_context()
    port = supervisor.GetInputPort("closest")
    outputs = []
    for k, closest in enumerate(closest_per_tick):
        port.FixValue(context, np.asarray(closest, dtype=float))
        simulator.AdvanceTo((k + 0.5) * period)
        outputs.append(
            tuple(
                float(supervisor.GetOutputPort(name).Eval(context)[0])
                for name in ("speed_scale", "protective_stop", "stop_count")
            )
        )
    return outputs


def test_supervisor_tick_by_tick_against_the_table():
    """A seeded zone sequence with long and one-tick stays in every zone (NONE included):
    each tick's scale, latch and count equal the table's, from the tick the zone arrives."""
    rng = np.random.default_rng(7)
    zones = []
    for zone in rng.choice([Zone.NONE, Zone.GREEN, Zone.YELLOW, Zone.RED], size=60):
        zones += [Zone(int(zone))] * int(rng.choice([1, 1, 2, 5]))
    # Edge cases the draw may miss: red left for one tick of yellow / of an empty cell, and a
    # one-tick red entry.
    zones += [Zone.RED, Zone.YELLOW, Zone.RED, Zone.NONE, Zone.RED, Zone.RED, Zone.GREEN]
    # The distance and slot index are not read: give them values unrelated to the zone.
    closest = [[rng.uniform(0.0, 3.0), float(z), rng.integers(-1, 3)] for z in zones]
    outputs = _run_supervisor(closest)
    expected = _expected_supervisor(zones, green=0.8, yellow=0.3)
    assert outputs == expected
    entries = [
        b == Zone.RED and a != Zone.RED for a, b in zip([None, *zones[:-1]], zones, strict=True)
    ]
    assert outputs[-1][2] == sum(entries) > 5


def test_supervisor_empty_cell_runs_green_and_nan_distance_keeps_the_zone():
    # What the classifier sends for an empty cell: [inf, GREEN, -1]; a NONE zone runs green too.
    # A NaN distance with a valid zone: the zone decides (red stops, yellow slows).
    closest = [
        [np.inf, Zone.GREEN, -1],
        [np.inf, Zone.NONE, -1],
        [np.nan, Zone.RED, 0],
        [np.nan, Zone.RED, np.nan],
        [np.nan, Zone.YELLOW, 0],
        [np.inf, Zone.NONE, -1],
    ]
    assert _run_supervisor(closest, green=0.8, yellow=0.3) == [
        (0.8, 0.0, 0.0),
        (0.8, 0.0, 0.0),
        (0.0, 1.0, 1.0),
        (0.0, 1.0, 1.0),
        (0.3, 0.0, 1.0),
        (0.8, 0.0, 1.0),
    ]


def test_supervisor_stops_on_a_zone_value_that_is_no_zone():
    """NaN or out-of-range zones come from a broken upstream: the arm must stop, not run."""
    for bad in (np.nan, 7.0, -3.0, 1.5):
        outputs = _run_supervisor([[1.0, Zone.GREEN, 0], [1.0, bad, 0]])
        assert outputs[-1][0] == 0.0 and outputs[-1][1] == 1.0, bad


def test_supervisor_rejects_bad_table():
    with pytest.raises(ValueError, match="yellow_scale=1.5"):
        ModeSupervisor(update_period=0.008, yellow_scale=1.5)
