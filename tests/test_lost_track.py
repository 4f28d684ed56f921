"""The lost-track rule closed loop: a person who passes out of view inside the protective area
is held in the zone he was last seen in (or a more cautious one) until the timeout.

The one default camera sees only the -y side of the base. The walker comes up beside the table
from -y, is last seen in red near y = 0 and stands on, unseen, in the blind +y side (truly in
yellow). SORT in the image (fusion "auto") drops him after max_age frames: nobody is seen and
the arm would resume beside him. The world tracker (fusion "world") holds him in red.

The same with an occluder: a tall screen between the camera and the walker hides him inside
the protective area, and the coverage check sees that shadow as blind (SORT with low-score
continuation, the default, keeps a track on the sliver of him that still shows).
"""

import numpy as np
import pytest

from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.zone_names import Zone

# Perception and duration are the caller's (a key given twice in one text is refused).
WALK = """
cameras: []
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
        scenario_text=WALK
        + f"perception: rendered\nperception_config: {{fusion: {fusion}}}\nduration: {duration}"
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


def assert_held_in_his_last_zone(log):
    """The walker of WALK, lost at his last seen move in yellow or red, is reported in that zone
    or a more cautious one, and never less cautious than the truth, until just before the
    timeout. Returns (the time he was lost, that zone, the held samples)."""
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
    return t_lost, zone, held


def test_the_world_tracker_holds_him_in_his_last_zone_until_the_timeout(world_log):
    log = world_log
    timeout = log.scenario.perception_config.world_tracker.lost_timeout
    t_lost, zone, held = assert_held_in_his_last_zone(log)
    if zone == int(Zone.RED):
        assert np.all(log.speed_scale[held] == 0.0)
    gone = log.times > t_lost + timeout + 0.05
    assert gone.sum() > 10 and np.all(log.zones[gone] == int(Zone.NONE))
    assert log.times[_gone(log)] == pytest.approx(t_lost + timeout, abs=0.1)


# An occluder: a 2.5 m screen beside the walker's path, between him and the camera. He is seen
# in yellow, walks on behind it toward the table (hidden from the camera, truly still in
# yellow) and stands there.
BEHIND_A_SCREEN = """
perception: rendered
cameras: []
random_seed: 3
coverage: {allow_blind_regions: true}
guards:
- {name: screen, points: [[0.45, -1.1], [0.45, -0.75]], height: 2.5}
operators:
- name: walker
  height: 1.6
  body_radius: 0.18
  path:
  - {xy: [0.7, -1.4], speed: 1.0, pause: 0.5}
  - {xy: [0.7, -0.85], pause: 4.0}
"""


def test_a_person_hidden_by_an_occluder_is_held_until_the_timeout():
    def run(fusion, duration, tracker="{}"):
        return simulate(
            scenario=load_scenario(
                scenario_text=BEHIND_A_SCREEN
                + f"perception_config: {{fusion: {fusion}, tracker: {tracker}}}\n"
                + f"duration: {duration}"
            )
        )

    # SORT without low-score continuation loses him behind the screen.
    sort = run("auto", 1.8, tracker="{continue_score: 0}")
    k = _gone(sort)
    assert sort.times[k] < 1.4 and all(_true_zone(sort, j) == 1 for j in range(k, len(sort.times)))
    # With it (the default) the detector's low scores on what still shows of him beside the
    # screen keep his track, in his true zone, within 0.25 m of him, to the end.
    kept = run("auto", 1.8)
    late = kept.times > 1.2
    assert np.all(kept.zones[late, 0] == int(Zone.YELLOW))
    offset = np.linalg.norm(
        kept.seen_states[late, 0, :2] - kept.operator_states[late, 0, :2], axis=1
    )
    assert offset.max() < 0.25
    world = run("world", 3.2)
    # SORT reported him max_age frames past his last detection: he was lost at about t_lost.
    config = world.scenario.perception_config
    t_lost = sort.times[k] - config.tracker.max_age / world.scenario.camera.fps
    assert _true_zone(world, int(np.searchsorted(world.times, t_lost))) == 1
    released = world.times[_gone(world)]
    assert released == pytest.approx(t_lost + config.world_tracker.lost_timeout, abs=0.15)
    held = (world.times > t_lost + 0.1) & (world.times < released - 0.05)
    assert held.sum() > 200
    # Held, never less cautious than the truth (yellow); its prediction walks on toward the
    # robot into red, and the arm stops for him.
    seen = world.zones[held].max(axis=1)
    assert np.all(seen >= int(Zone.YELLOW))
    assert (seen == int(Zone.RED)).any() and np.all(world.speed_scale[held][seen == 2] == 0.0)
    # The screen's shadow is blind to the coverage check as well (it renders the cell with its
    # guards): where he stands is seen without the screen and not with it, so `simulate`
    # would refuse this cell without the opt-out.
    from barrierless.verification.coverage import compute_coverage

    def seen_where_he_stands(text):
        result = compute_coverage(
            load_scenario(scenario_text=text), heights_m=[1.6], grid_step_m=0.05
        )
        i = int(np.argmin(np.abs(result.ys_m + 0.85)))
        j = int(np.argmin(np.abs(result.xs_m - 0.7)))
        return bool(result.covered[0, i, j])

    assert not seen_where_he_stands(BEHIND_A_SCREEN)
    assert seen_where_he_stands(BEHIND_A_SCREEN.replace("height: 2.5", "height: 0.3"))
