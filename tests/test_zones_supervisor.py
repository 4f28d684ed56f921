"""ZoneClassifier at its boundaries and the static-mode supervisor table."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from barrierless.ssm import compute_ssm
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.supervisor import ModeSupervisor, static_mode_speed_scale
from barrierless.systems.zones import Zone, ZoneClassifier, classify_distances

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
    assert STATE_SIZE == 4


def test_classifier_empty_cell_is_green():
    _, _, closest = _classifier_outputs([[0.0, 0.0, 0.0, 0.0]])
    assert np.isinf(closest[0]) and closest[1] == Zone.GREEN and closest[2] == -1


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


def test_supervisor_rejects_bad_table():
    with pytest.raises(ValueError, match="yellow_scale=1.5"):
        ModeSupervisor(update_period=0.008, yellow_scale=1.5)
