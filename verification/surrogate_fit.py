"""Fits the perception surrogate's statistics on recordings of the rendered chain.

The recordings are those of ``barrierless evaluate zones`` (``DIR/recordings/*.json``, one
:class:`~barrierless.verification.zone_metrics.FrameRecord` per camera frame). For every frame
and true operator the fit computes the head disc's visible share inside the valid depth area and
its distance from the area's edge, as the surrogate does, and counts whether the detector put a
detection on the head (within half its radius, at least 4 px). The reported positions of matched,
measured (not coasting) tracks give the horizontal error and, where the records carry heights
(recordings made since they do), the height error (head top, estimated minus true). The
horizontal error is split into a constant part per person (a true operator of one recording:
the mean of his errors) and the rest: the spread of those means about the overall bias is
``horizontal_offset_covariance_m2``, that of each error about its person's mean
``horizontal_covariance_m2``.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from barrierless.systems.perception_surrogate import SurrogateStatistics, head_visibility
from barrierless.verification.zone_metrics import FrameRecord, match_tracks, record_from_json

VISIBILITY_EDGES = (0.0, 0.25, 0.5, 0.75, 0.95, 1.0 + 1e-9)
BORDER_EDGES_PX = (0.0, 10.0, 20.0, 40.0, 80.0, 1e9)
# A detection within this share of the head's projected radius (and at least the floor) is on
# the head.
_ON_HEAD_SHARE, _ON_HEAD_FLOOR_PX = 0.5, 4.0


def load_recordings(folder: str | pathlib.Path, *, check=None) -> list[list[FrameRecord]]:
    """The FrameRecords of every recording an ``evaluate zones`` run kept in ``folder``.
    ``check(file, the scenario YAML it was recorded with or None)``, if given, is called on each
    file as it is read, before its frames are (it raises to refuse the file).

    Raises:
        ValueError: no recording there, or a file that is not one.
    """
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise ValueError(
            f"{str(folder)!r}: "
            + ("is a file, not a folder" if folder.exists() else "no such folder")
        )
    files = sorted((folder / "recordings").glob("*.json")) or sorted(folder.glob("*.json"))
    if not files:
        raise ValueError(f"{str(folder)!r} holds no evaluate-zones recordings (recordings/*.json)")
    recordings = []
    for path in files:
        try:
            data = json.loads(path.read_text())
            recorded_with = data.get("scenario") if isinstance(data, dict) else None
        except ValueError as error:
            raise ValueError(f"{path}: not an evaluate-zones recording: {error}") from error
        if check is not None:  # outside the try: its own errors are not this file's format
            check(path, recorded_with)
        try:
            frames = data["records"] if isinstance(data, dict) else data
            recordings.append([record_from_json(frame) for frame in frames])
        except (KeyError, ValueError, TypeError) as error:
            raise ValueError(f"{path}: not an evaluate-zones recording: {error}") from error
    return recordings


def fit_surrogate(
    recordings: list[list[FrameRecord]],
    *,
    width: int,
    height: int,
    border_px,
    height_errors: np.ndarray | None = None,
    source: str = "",
) -> SurrogateStatistics:
    """Detection probability by visibility and border distance, and the position error.

    Args:
        recordings: the rendered chain's frame records.
        width, height: image size, px.
        border_px: [left, right, top, bottom] band without depth, px.
        height_errors: height errors, m, to fit instead of those of the records (bias and
            sigma are fitted on them; with neither, the height error is taken as zero and the
            statistics say so).
        source: a description of the recordings, stored with the statistics.

    Returns:
        The statistics. A bin without data takes the pooled probability of its visibility row
        (or 0 when the row is empty too); each bin's estimate is (k + 0.5) / (n + 1).
    """
    shape = (len(VISIBILITY_EDGES) - 1, len(BORDER_EDGES_PX) - 1)
    seen, count = np.zeros(shape), np.zeros(shape)
    errors, measured_heights, person_of_error = [], [], []
    frames = heads = 0
    for k, records in enumerate(recordings):
        for record in records:
            frames += 1
            n = len(record.true_xy)
            if n == 0:
                continue
            visible, border = head_visibility(
                record.true_uv, record.radius_px, width=width, height=height, border_px=border_px
            )
            for i in range(n):
                if visible[i] <= 0.0:
                    continue
                heads += 1
                a = np.searchsorted(VISIBILITY_EDGES, visible[i], side="right") - 1
                b = np.searchsorted(BORDER_EDGES_PX, border[i], side="right") - 1
                count[a, b] += 1
                if len(record.detections):
                    gap = np.linalg.norm(record.detections[:, :2] - record.true_uv[i], axis=1)
                    near = max(_ON_HEAD_SHARE * record.radius_px[i], _ON_HEAD_FLOOR_PX)
                    seen[a, b] += float(gap.min() <= near)
            for i, j in match_tracks(record):
                if not record.track_predicted[j]:
                    errors.append(record.track_xy[j] - record.true_xy[i])
                    person_of_error.append((k, int(i)))
                    if record.true_height is not None and record.track_height is not None:
                        measured_heights.append(record.track_height[j] - record.true_height[i])
    probability = (seen + 0.5) / (count + 1.0)
    for a in range(shape[0]):
        row = count[a].sum()
        pooled = (seen[a].sum() + 0.5) / (row + 1.0) if row else 0.0
        probability[a, count[a] == 0] = pooled
    errors = np.asarray(errors).reshape(-1, 2)
    bias = errors.mean(axis=0) if len(errors) else np.zeros(2)
    cov, offset_cov = _split_horizontal_error(errors, person_of_error)
    if height_errors is None and len(measured_heights) > 1:
        height_errors = np.asarray(measured_heights)
    if height_errors is not None and len(height_errors) > 1:
        h_bias, h_sigma = float(np.mean(height_errors)), float(np.std(height_errors, ddof=1))
    else:
        h_bias, h_sigma = 0.0, 0.0
        source = f"{source}; height error not measured (taken as 0)".lstrip("; ")
    return SurrogateStatistics(
        visibility_edges=VISIBILITY_EDGES,
        border_edges_px=BORDER_EDGES_PX,
        detection_probability=tuple(map(tuple, probability.tolist())),
        horizontal_bias_m=tuple(float(x) for x in bias),
        horizontal_covariance_m2=tuple(map(tuple, np.asarray(cov).tolist())),
        height_bias_m=h_bias,
        height_sigma_m=h_sigma,
        source=source,
        frames=frames,
        heads=heads,
        horizontal_offset_covariance_m2=tuple(map(tuple, np.asarray(offset_cov).tolist())),
    )


def _split_horizontal_error(errors: np.ndarray, person: list) -> tuple[np.ndarray, np.ndarray]:
    """(frame-to-frame covariance about each person's mean, covariance of the people's means);
    with fewer than two people the whole error counts as frame to frame."""
    if len(errors) <= 2:
        return np.zeros((2, 2)), np.zeros((2, 2))
    keys = {p: n for n, p in enumerate(sorted(set(person)))}
    if len(keys) < 2:
        return np.cov(errors.T), np.zeros((2, 2))
    index = np.array([keys[p] for p in person])
    means = np.array([errors[index == n].mean(axis=0) for n in range(len(keys))])
    return np.cov((errors - means[index]).T), np.cov(means.T)
