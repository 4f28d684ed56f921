"""The README's architecture figure is drawn from the Diagram the code builds today."""

import pathlib

from barrierless.diagrams.architecture import architecture_dot
from barrierless.diagrams.cell import build_cell
from barrierless.scenario_loading import load_scenario

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"


def test_committed_architecture_figure_matches_the_built_cell():
    cell = build_cell(load_scenario(scenario_text="{perception: rendered}"))
    committed = (DOCS / "architecture.dot").read_text()
    assert architecture_dot(cell) == committed, (
        "docs/architecture.dot is out of date: rerun `barrierless architecture --out docs` "
        "and commit docs/architecture.dot and docs/architecture.png"
    )
    # The picture shows every port of the hardware seam.
    for port in ("ur3.position_commanded", "camera_east.depth_image_16u", "world_tracker"):
        assert port in committed
