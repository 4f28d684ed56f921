"""`barrierless fit-surrogate`: the perception surrogate's statistics from evaluate-zones runs."""

from __future__ import annotations

import pathlib

from barrierless.scenario import Scenario, ScenarioError, scene_cameras
from barrierless.scenario_loading import load_scenario
from barrierless.systems.pinhole import camera_intrinsics
from barrierless.verification.surrogate_fit import fit_surrogate, load_recordings


def fit_surrogate_command(*, folders: list[str], out: pathlib.Path, scenario: Scenario) -> dict:
    """Fits the statistics on the recordings kept in ``folders`` and writes them to ``out``.

    Args:
        folders: ``evaluate zones --out`` folders (their ``recordings/*.json``).
        out: the statistics file to write (JSON).
        scenario: gives the camera's image size and the depth noise's border band.

    Returns:
        A summary: frames, heads, the detection probability table, the position error.
    """
    camera = scene_cameras(scenario)[0]  # the recordings' camera (one-camera recordings)

    def same_camera(path, text):  # each file as it is read: a refusal comes before the rest
        _check_same_camera(path, text, camera)

    recordings = [r for folder in folders for r in load_recordings(folder, check=same_camera)]
    intrinsics = camera_intrinsics(camera.config)
    statistics = fit_surrogate(
        recordings,
        width=intrinsics.width(),
        height=intrinsics.height(),
        border_px=camera.depth_noise.border_px,
        source=f"{len(recordings)} evaluate-zones recordings in {', '.join(folders)}",
    )
    if statistics.frames == 0 or statistics.heads == 0:
        raise ValueError(
            f"recordings in {', '.join(folders)} hold {statistics.frames} frames and "
            f"{statistics.heads} in-view heads: nothing to fit (no file written)"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(statistics.to_json())
    return {
        "frames": statistics.frames,
        "heads": statistics.heads,
        "recordings": len(recordings),
        "statistics": statistics,
    }


def _what_the_fit_reads(camera) -> tuple:
    """What of a scene camera the fit reads: the image size and the depth border band."""
    return (int(camera.config.width), int(camera.config.height), list(camera.depth_noise.border_px))


def _check_same_camera(path: pathlib.Path, recorded_scenario: str | None, camera) -> None:
    """A ValueError if the recording at ``path`` was made with a camera of another image size
    or border band than ``camera`` (the fit would read the wrong ones); a recording that keeps
    no scenario, or one that no longer loads here, is taken as it is."""
    if recorded_scenario is None:
        return
    try:
        cameras = scene_cameras(load_scenario(None, scenario_text=recorded_scenario))
    except ScenarioError:
        return
    recorded, given = _what_the_fit_reads(cameras[0]), _what_the_fit_reads(camera)
    if len(cameras) != 1 or recorded != given:
        raise ValueError(
            f"{path}: was recorded with {len(cameras)} camera(s), the first "
            f"{recorded[0]} x {recorded[1]} px with border band {recorded[2]}, where the "
            f"scenario (--scenario; default: the default cell's first camera) gives {given[0]} x "
            f"{given[1]} px with {given[2]}: give --scenario the scenario the recordings were "
            "made with (the scenario.yaml beside them)"
        )
