"""Coverage: a hand-checkable camera over flat floor, and the default cell's blind side."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from barrierless.scenario import ScenarioError
from barrierless.scenario_loading import load_scenario
from barrierless.verification.coverage import (
    CameraView,
    compute_coverage,
    coverage_verdict,
    protective_radius,
    region_polygons,
    sees_whole_head,
)

FX, W, H = 525.0, 640, 480
K = np.array([[FX, 0, 319.5], [0, FX, 239.5], [0, 0, 1.0]])


def _straight_down(height: float, border=(8, 8, 4, 4)) -> CameraView:
    """A camera `height` above flat floor looking straight down (optical axis -z)."""
    X_WC = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.0, 0.0, height])
    return CameraView(
        name="down",
        K=K,
        X_WC=X_WC,
        static_depth_m=np.full((H, W), height),  # the floor
        border_px=border,
        depth_range_m=(0.5, 4.5),
    )


def test_straight_down_over_flat_floor_covers_the_known_footprint():
    camera_height, head_centre_z, r = 3.45, 1.64, 0.11
    view = _straight_down(camera_height)
    z = camera_height - head_centre_z
    r_px = FX * r / z
    # The whole disc inside the valid area: u in [8 + r_px, 631 - r_px], v in [4 + r_px, 475 - r_px].
    # With the camera turned about x, image u runs along world x and image v along -y.
    x_lo, x_hi = ((8 + r_px - 319.5) * z / FX, (631 - r_px - 319.5) * z / FX)
    y_hi, y_lo = (-(4 + r_px - 239.5) * z / FX, -(475 - r_px - 239.5) * z / FX)
    step = 0.01
    xs = np.arange(-1.5, 1.5, step)
    ys = np.arange(-1.2, 1.2, step)
    X, Y = np.meshgrid(xs, ys)
    centres = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, head_centre_z)])
    seen = sees_whole_head(view, centres, r).reshape(X.shape)
    expected = (X >= x_lo) & (X <= x_hi) & (Y >= y_lo) & (Y <= y_hi)
    # Exact up to the grid cells that the rectangle's edges cut.
    assert np.mean(seen != expected) < 4 * step * (1 / (x_hi - x_lo) + 1 / (y_hi - y_lo))
    assert seen.sum() * step**2 == pytest.approx((x_hi - x_lo) * (y_hi - y_lo), rel=0.03)


def test_an_object_in_front_of_the_head_hides_it():
    view = _straight_down(3.45)
    # A box top 2.2 m high fills the image's left half (u < 320).
    view.static_depth_m[:, :320] = 3.45 - 2.2
    left = np.array([[-0.4, 0.0, 1.64]])  # u < 320: under the box's top
    right = np.array([[0.4, 0.0, 1.64]])
    assert not sees_whole_head(view, left, 0.11)[0]
    assert sees_whole_head(view, right, 0.11)[0]
    # Below the range: too close to the camera.
    assert not sees_whole_head(view, np.array([[0.4, 0.0, 3.2]]), 0.11)[0]


def test_region_polygons_outline_a_square():
    xs = ys = np.arange(0.0, 1.0, 0.1)
    mask = np.zeros((10, 10), dtype=bool)
    mask[2:5, 3:7] = True
    (polygon,) = region_polygons(xs, ys, mask)
    xy = np.asarray(polygon)
    assert xy[:, 0].min() == pytest.approx(0.25) and xy[:, 0].max() == pytest.approx(0.65)
    assert xy[:, 1].min() == pytest.approx(0.15) and xy[:, 1].max() == pytest.approx(0.45)


def test_the_one_camera_cell_is_blind_on_the_side_its_camera_does_not_see():
    scenario = load_scenario("one_camera")
    result = compute_coverage(scenario, heights_m=np.array([1.0, 1.75]), grid_step_m=0.05)
    assert result.radius_m == pytest.approx(max(1.54943, protective_radius(scenario)))
    fractions = result.covered_fraction()
    assert np.all(fractions < 0.6) and fractions[1] < fractions[0]  # taller: smaller footprint

    def seen(x, y, k=1):
        i = int(np.argmin(np.abs(result.ys_m - y)))
        j = int(np.argmin(np.abs(result.xs_m - x)))
        return bool(result.covered[k, i, j])

    assert seen(0.0, -1.0) and seen(0.25, -0.7)  # the camera's side, as the README says
    assert not seen(0.0, 1.0) and not seen(-1.2, 0.0) and not seen(1.2, 0.0)


def test_coverage_command_writes_json_and_png(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "coverage",
            "--scenario",
            "one_camera",
            "--out",
            str(tmp_path),
            "--heights",
            "1.5",
            "1.75",
            "0.25",
            "--grid",
            "0.05",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "coverage.json").read_text())
    assert [h["head_height_m"] for h in summary["heights"]] == [1.5, 1.75]
    assert not summary["fully_covered"] and summary["heights"][1]["blind_region"]
    assert (tmp_path / "coverage.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "NOT covered: people can reach blind regions" in run.stdout


def test_a_path_through_a_guard_is_refused():
    fence = "guards: [{name: wall, points: [[-1.0, -1.0], [1.0, -1.0]]}]"
    walk = "operators: [{name: w, path: [{xy: [0.0, -2.0], speed: 1.0}, {xy: [0.0, -0.7]}]}]"
    with pytest.raises(ScenarioError, match=r"operators\[0\]\.path\[0\].*through guards\[0\]"):
        load_scenario(None, scenario_text=f"{{{fence}, {walk}}}")
    # Around it is fine.
    around = "operators: [{name: w, path: [{xy: [1.5, -2.0], speed: 1.0}, {xy: [1.5, -0.7]}]}]"
    load_scenario(None, scenario_text=f"{{{fence}, {around}}}")


def test_guards_close_the_blind_regions_of_the_fenced_cell():
    fenced = load_scenario("fenced_cell", scenario_text="{coverage: {grid_step: 0.04}}")
    assert coverage_verdict(fenced) == ""
    # Without its fences the same cell has holes, named in one line with the fix.
    open_cell = dataclasses.replace(fenced, guards=[], operators=[])
    verdict = coverage_verdict(open_cell, source="open.yaml")
    assert verdict.startswith("open.yaml: the protective area") and "\n" not in verdict
    assert "add cameras, or guards" in verdict
    # A gap in the outer fence opens a hole again.
    gapped = dataclasses.replace(
        fenced,
        guards=[dataclasses.replace(fenced.guards[0], points=fenced.guards[0].points[:-2])]
        + fenced.guards[1:],
    )
    assert coverage_verdict(gapped) != ""


def _simulate(scenario_path, out):
    """`barrierless simulate` in a subprocess, without replay or progress."""
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "simulate",
            "--scenario",
            str(scenario_path),
            "--out",
            str(out),
            "--no-replay",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_simulate_refuses_a_blind_cell_and_flags_an_allowed_one(tmp_path):
    blind = tmp_path / "blind.yaml"
    blind.write_text("duration: 0.5\ncameras: []\n")  # the one-camera cell
    run = _simulate(blind, tmp_path / "out")
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "blind regions that people can reach" in run.stderr
    assert not (tmp_path / "out").exists()
    allowed = tmp_path / "allowed.yaml"
    allowed.write_text("duration: 0.5\ncameras: []\ncoverage: {allow_blind_regions: true}\n")
    run = _simulate(allowed, tmp_path / "out")
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines()[0].startswith("RUN WITH BLIND REGIONS")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert next(iter(summary)) == "warning" and "blind regions" in summary["warning"]


def test_the_coverage_is_the_cells_whichever_arm_model_runs_it():
    """worst_case_approach's outstretched arm hides a patch at 1.0 m from the default cell's
    cameras; the kinematic arm (posed by its own source, not the plant) must see it too."""
    holes = [
        compute_coverage(
            load_scenario("worst_case_approach", scenario_text=f"{{station: {{arm: {arm}}}}}"),
            heights_m=np.array([1.0]),
            grid_step_m=0.05,
        ).holes()
        for arm in ("dynamic", "kinematic")
    ]
    assert holes[0].any()
    np.testing.assert_array_equal(holes[0], holes[1])
