"""`barrierless fit-surrogate`: the perception surrogate's statistics from evaluate-zones runs."""

from __future__ import annotations

import pathlib

from pydrake.common.yaml import yaml_dump_typed

from barrierless.scenario import Scenario, scene_cameras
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
    recorded_with = []
    recordings = [r for folder in folders for r in load_recordings(folder, scenarios=recorded_with)]
    camera = scene_cameras(scenario)[0]  # the recordings' camera (one-camera recordings)
    for path, text in recorded_with:
        _check_same_camera(path, text, camera)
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


def _camera_text(camera) -> str:
    """What of a scene camera the fit reads: its CameraConfig and the depth border band."""
    return yaml_dump_typed(camera.config) + f"border_px: {list(camera.depth_noise.border_px)}\n"


def _check_same_camera(path: pathlib.Path, recorded_scenario: str | None, camera) -> None:
    """A ValueError if the recording at ``path`` was made with another camera than ``camera``
    (the fit would read the wrong image size and border band); a recording that keeps no
    scenario is taken as it is."""
    if recorded_scenario is None:
        return
    cameras = scene_cameras(load_scenario(None, scenario_text=recorded_scenario))
    if len(cameras) != 1 or _camera_text(cameras[0]) != _camera_text(camera):
        raise ValueError(
            f"{path}: was recorded with {len(cameras)} camera(s) "
            f"({cameras[0].config.name!r} first) unlike the --scenario's {camera.config.name!r} "
            "(another camera, image size or border band): give --scenario the scenario the "
            "recordings were made with (the scenario.yaml beside them)"
        )
