"""Shared test scenes."""

import pytest

# Three people standing under the cell's camera in red, yellow and green (heights 1.55, 1.95
# and 1.75 m), as scenario override text for `one_operator`; the detector kind is filled in.
THREE_PEOPLE_TEXT = (
    "{{perception: rendered, cameras: [], duration: 0.5, random_seed: 31337,"
    " perception_config: {{detector: {{kind: {kind}}}}}, operators: ["
    "{{name: a, height: 1.55, path: [{{xy: [0.30, -0.70]}}]}},"
    "{{name: b, height: 1.95, path: [{{xy: [-0.40, -1.20]}}]}},"
    "{{name: c, height: 1.75, body_radius: 0.2, path: [{{xy: [0.35, -1.70]}}]}}]}}"
)


@pytest.fixture
def three_people_records():
    """The perception records of THREE_PEOPLE_TEXT with a given detector kind."""

    def record(kind: str):
        from barrierless.scenario_loading import load_scenario
        from barrierless.verification.perception_eval import record_perception

        return record_perception(
            load_scenario("one_operator", scenario_text=THREE_PEOPLE_TEXT.format(kind=kind))
        )

    return record
