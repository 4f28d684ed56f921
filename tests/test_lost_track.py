"""The lost-track rule closed loop: a person who passes out of view inside the protective area
is held in the zone he was last seen in (or a more cautious one) until the timeout.

The one default camera sees only the -y side of the base. The walker comes up beside the table
from -y, is last seen in red near y = 0 and stands on, unseen, in the blind +y side (truly in
yellow). SORT in the image (fusion "auto") drops him after max_age frames: nobody is seen and
the arm would resume beside him. The world tracker (fusion "world") holds him in red.
"""

import numpy as np
import pytest

from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.zone_names import Zone

WALK = """
perception: rendered
duration: 3.5
random_seed: 3
coverage: {allow_blind_regions: true}
operators:
- name: walker
  height: 1.6
  body_radius: 0.18
  path:
  - {xy: [0.68, -1.3], speed: 1.0}
  - {xy: [0.68, 0.6]}
"""


def _run(fusion: str, duration: float):
    scenario = load_scenario(
        scenario_text=WALK + f"perception_config: {{fusion: {fusion}}}\nduration: {duration}"
    )
    return simulate(scenario=scenario)


def _last_move(log):
    """Index of the last log sample at which a present slot's seen position moved: for the
    world tracker the last match (a missed track is reported where it was last seen while its
    prediction walks away from the base)."""
    present = log.seen_states[:, :, 3] > 0.5
    moved = np.any(np.abs(np.diff(log.seen_states[:, :, :3], axis=0)) > 0, axis=2)
    moved &= present[1:] & present[:-1]
    return int(np.flatnonzero(moved.any(axis=1))[-1]) + 1


def _gone(log):
    """Index of the first log sample from which on nobody is seen."""
    seen = np.flatnonzero((log.zones != int(Zone.NONE)).any(axis=1))
    return int(seen[-1]) + 1


def _true_zone(log, k):
    distance = float(np.hypot(*log.operator_states[k, 0, :2]))
    return 2 if distance <= log.ssm.S_a_m else 1 if distance <= log.ssm.S_b_m else 0


def test_sort_alone_loses_the_person_inside_the_protective_area():
    log = _run("auto", 2.4)
    k = _gone(log)
    assert np.all(log.zones[k:] == int(Zone.NONE)) and log.times[-1] - log.times[k] > 0.2
    # He is still there, in yellow, unseen.
    assert all(_true_zone(log, j) == 1 for j in range(k, len(log.times)))


@pytest.fixture(scope="module")
def world_log():
    return _run("world", 4.2)


def test_the_world_tracker_holds_him_in_his_last_zone_until_the_timeout(world_log):
    log = world_log
    timeout = log.scenario.perception_config.world_tracker.lost_timeout
    k = _last_move(log)
    t_lost, zone = log.times[k], int(log.zones[k].max())
    assert zone >= int(Zone.YELLOW)
    held = (log.times > t_lost) & (log.times < t_lost + timeout - 0.05)
    assert held.sum() > 200
    seen = log.zones[held].max(axis=1)
    assert np.all(seen >= zone)
    # Never less cautious than the truth (he stands in yellow, unseen).
    assert all(z >= _true_zone(log, j) for z, j in zip(seen, np.flatnonzero(held), strict=True))
    if zone == int(Zone.RED):
        assert np.all(log.speed_scale[held] == 0.0)
    gone = log.times > t_lost + timeout + 0.05
    assert gone.sum() > 10 and np.all(log.zones[gone] == int(Zone.NONE))
    assert log.times[_gone(log)] == pytest.approx(t_lost + timeout, abs=0.1)
