"""`barrierless fit-surrogate`: the perception surrogate's statistics from evaluate-zones runs."""

from __future__ import annotations

import pathlib

from barrierless.scenario import Scenario, scene_cameras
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
    recordings = [r for folder in folders for r in load_recordings(folder)]
    camera = scene_cameras(scenario)[0]  # the recordings' camera (one-camera recordings)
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
