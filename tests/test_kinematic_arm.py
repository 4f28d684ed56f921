"""The kinematic arm option: same station ports, the arm exactly where it is commanded."""

import numpy as np
import pytest

from barrierless.diagrams.simulate import simulate
from barrierless.diagrams.station import make_station
from barrierless.scenario_loading import load_scenario
from barrierless.verification.metrics import summarize


def _ports(station):
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    return inputs, outputs


def test_kinematic_and_dynamic_stations_offer_the_same_ports():
    for perception in ("ground_truth", "rendered"):

        def text(arm, perception=perception):
            return f"{{perception: {perception}, station: {{arm: {arm}}}}}"

        dynamic = make_station(load_scenario("one_operator", scenario_text=text("dynamic")))
        kinematic = make_station(load_scenario("one_operator", scenario_text=text("kinematic")))
        assert _ports(kinematic) == _ports(dynamic)


def test_the_kinematic_arm_is_where_it_is_commanded_and_stops_like_the_dynamic_one():
    runs = {
        arm: simulate(
            scenario=load_scenario(
                "worst_case_approach", scenario_text=f"{{duration: 4.0, station: {{arm: {arm}}}}}"
            )
        )
        for arm in ("dynamic", "kinematic")
    }
    kinematic = runs["kinematic"]
    np.testing.assert_array_equal(kinematic.arm_q, kinematic.arm_q_commanded)
    # The dynamic arm lags its command; the kinematic one does not.
    dynamic = runs["dynamic"]
    assert np.abs(dynamic.arm_q - dynamic.arm_q_commanded).max() > 1e-4
    a, b = summarize(dynamic), summarize(kinematic)
    assert a["stops"] == b["stops"] == 1
    assert b["stop_times_s"][0] == pytest.approx(a["stop_times_s"][0], abs=0.02)
    assert b["min_separation_m"] == pytest.approx(a["min_separation_m"], abs=0.01)
    assert b["contact_while_moving"] and a["contact_while_moving"]


def test_an_unknown_arm_model_is_refused_with_its_field():
    with pytest.raises(ValueError, match=r"station\.arm='rigid': must be one of"):
        load_scenario("one_operator", scenario_text="{station: {arm: rigid}}")
