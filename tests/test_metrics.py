"""Run metrics on hand-built logs."""

import types

import numpy as np
import pytest

from barrierless.systems.zones import Zone
from barrierless.verification.metrics import (
    contact_while_moving,
    count_rising_edges,
    ground_truth_zones,
    max_speed_while_stopped,
    routine_cycles,
    stop_events,
    time_in_zone,
    time_weighted_mean,
    zone_sequence,
)

G, Y, R, N = int(Zone.GREEN), int(Zone.YELLOW), int(Zone.RED), int(Zone.NONE)


def test_time_in_zone_and_sequence():
    times = np.arange(8) * 0.5
    zones = np.array([G, G, Y, R, R, Y, N, G])
    assert time_in_zone(times, zones, 0.5) == {"green": 2.0, "yellow": 1.0, "red": 1.0}
    assert zone_sequence(zones) == ["green", "yellow", "red", "yellow", "green"]
    assert zone_sequence(np.array([N, N])) == []


def test_ground_truth_zones_uses_base_and_presence():
    states = np.array(
        [[[1.0, 1.0, 1.7, 1.0], [1.0, 1.0, 1.7, 0.0]], [[1.0, 2.2, 1.7, 1.0], [1.0, 1.4, 1.7, 1.0]]]
    )
    zones = ground_truth_zones(states, np.array([1.0, 0.5]), S_a=0.8, S_b=1.55)
    assert zones.tolist() == [[R, N], [G, Y]]


def test_mean_and_edges():
    times = np.array([0.0, 1.0, 3.0])
    assert time_weighted_mean(times, np.array([1.0, 0.5, 0.0]), 1.0) == pytest.approx((1 + 1) / 4)
    assert count_rising_edges(np.array([1, 1, 0, 1, 0, 0, 1])) == 3
    assert count_rising_edges(np.array([0, 0])) == 0


def test_stop_events_and_standstill():
    dt = 0.01
    times = np.arange(100) * dt
    stop = np.zeros(100)
    stop[20:60] = 1
    speed = np.ones(100)
    speed[20:45] = np.linspace(1.0, 0.0, 25)  # decelerates for 0.25 s
    speed[45:60] = 0.0
    arm_v = np.column_stack([speed, -0.5 * speed] + [np.zeros(100)] * 4)
    (event,) = stop_events(times, stop, arm_v, standstill_speed=0.05)
    assert event["t_request_s"] == pytest.approx(0.20)
    assert event["stop_time_s"] == pytest.approx(0.24, abs=dt + 1e-9)
    assert max_speed_while_stopped(times, stop, arm_v, settle_s=0.3) == 0.0
    assert max_speed_while_stopped(times, stop, arm_v, settle_s=0.1) > 0.5
    # A robot that keeps moving in red is caught.
    arm_v[50, 0] = 0.7
    assert max_speed_while_stopped(times, stop, arm_v, settle_s=0.3) == pytest.approx(0.7)


def test_contact_while_moving_tells_a_stopped_robot_apart():
    separation = np.array([0.3, 0.1, -0.02, -0.05, 0.2])
    arm_v = np.zeros((5, 6))
    arm_v[:2, 1] = 1.0  # moving while clear, stopped while touched
    assert contact_while_moving(separation, arm_v) == (False, 0.1)
    arm_v[2, 3] = -0.5  # still moving at the first touch
    assert contact_while_moving(separation, arm_v) == (True, -0.02)
    assert contact_while_moving(separation, np.zeros((5, 6))) == (False, float("inf"))


def test_routine_cycles_integrate_the_path_speed_over_the_loop():
    times = np.arange(0.0, 60.0, 1.0 / 128)
    speed = np.where(times < 30.0, 1.0, 0.5)  # 30 s at full speed, 30 s at half
    log = types.SimpleNamespace(
        times=times,
        path_speed=speed,
        loop_duration_s=9.0,
        simulated_s=60.0,
        scenario=types.SimpleNamespace(rates=types.SimpleNamespace(log_period=1.0 / 128)),
    )
    cycles = routine_cycles(log)
    assert cycles["cycles_completed"] == 5  # 45 s of path time / 9 s
    assert cycles["cycles_per_minute"] == pytest.approx(5.0)
