"""Every shipped scenario's summary figures stay what they were before the station split.

``tests/data/shipped_summaries.json`` holds ``summary.json`` of each shipped scenario, recorded
with ``barrierless simulate`` at the commit it names, before the cell was split into station and
safety controller (issue 7). A change that alters the cell's behaviour fails here; a change meant
to alter it must record the figures anew and say why in its commit.

The figures were recorded on the one-camera cell, the default cell then. The default cell has
five ceiling cameras now; ground-truth runs do not depend on the cameras, and the rendered one
(`two_operators`) runs on the one camera it was recorded with (`ONE_CAMERA`), so the lock still
holds the one-camera chain (detector, SORT, estimator) to its behaviour. The five-camera
`two_operators` is `make demo`'s run (README, Scenarios).
"""

from __future__ import annotations

import json
import pathlib

import pytest

from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.verification.metrics import summarize

REFERENCE = json.loads(
    (pathlib.Path(__file__).parent / "data" / "shipped_summaries.json").read_text()
)["scenarios"]
# Scenario overrides that run a shipped scenario on the cell its figures were recorded on.
ONE_CAMERA = "{cameras: [], coverage: {allow_blind_regions: true}}"
RECORDED_ON = {"two_operators": ONE_CAMERA}
# One log sample (1/128 s): a stop time or a zone time may move by a sample when the same
# motion is computed in another order; anything larger is a change of behaviour.
LOG_PERIOD_S = 1.0 / 128.0


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_shipped_scenario_behaves_as_recorded(name):
    expected = REFERENCE[name]
    log = simulate(scenario=load_scenario(name, scenario_text=RECORDED_ON.get(name, "")))
    log.scenario_name = name
    got = summarize(log)

    assert got["mode"] == expected["mode"] and got["perception"] == expected["perception"]
    assert got["duration_s"] == pytest.approx(expected["duration_s"])
    assert got["min_separation_m"] == pytest.approx(expected["min_separation_m"], abs=1e-3)
    assert got["min_separation_while_moving_m"] == pytest.approx(
        expected["min_separation_while_moving_m"], abs=1e-3
    )
    assert got["contact"] == expected["contact"]
    assert got["contact_while_moving"] == expected["contact_while_moving"]
    assert got["stops"] == expected["stops"]
    assert got["stop_times_s"] == pytest.approx(expected["stop_times_s"], abs=LOG_PERIOD_S)
    assert got["closest_zone_sequence"] == expected["closest_zone_sequence"]
    assert got["closest_zone_sequence_true"] == expected["closest_zone_sequence_true"]
    for zone, seconds in expected["time_in_zone_s"].items():
        assert got["time_in_zone_s"][zone] == pytest.approx(seconds, abs=2 * LOG_PERIOD_S)
    assert got["mean_speed_scale"] == pytest.approx(expected["mean_speed_scale"], abs=5e-3)
    assert got["zone_boundaries_m"] == pytest.approx(expected["zone_boundaries_m"])
    assert set(got["operators"]) == set(expected["operators"])
    for operator, summary in expected["operators"].items():
        mine = got["operators"][operator]
        assert mine["zone_sequence"] == summary["zone_sequence"]
        assert mine.get("zone_sequence_seen") == summary.get("zone_sequence_seen")
        assert mine["min_base_distance_m"] == pytest.approx(
            summary["min_base_distance_m"], abs=1e-6
        )
