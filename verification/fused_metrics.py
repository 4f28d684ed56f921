"""Perception metrics of a cell with several cameras, per camera and fused (pure functions, tested
on hand-built frames); `verification.fused_eval` produces the frames from a simulated recording.

A :class:`FusedFrame` holds one frame-set: the truth, each camera's view of every head (projected
centre, image radius, visible share of the head disc in that camera's label image), the world
heads of every camera (the head locator's output, one row per detection after one head per
person) and the fused world tracker's reported tracks. From it:

* **Fused** (:func:`fused_record`): a head is in view when it is in view of at least one camera
  (half its disc visible, `verification.detection_metrics.IN_VIEW_VISIBLE_FRACTION`); the
  fused tracks are scored against all heads with the zone table's rules
  (`verification.zone_metrics`).
* **Per camera** (:func:`camera_records`): a camera's detections are scored against the heads
  in its view; its *own tracks* come from the world tracker's step run on that camera's heads
  alone, with that camera's footprint and no holding of lost tracks (``lost_timeout`` 0: a
  missed track coasts ``max_age`` frames and is deleted, as SORT does), so that a person who
  walks out of one camera's view into the next is not charged to the first camera as a ghost.
  Its tracks are scored against the heads in its view.
* **Hand-overs** (:func:`handover_metrics`): a hand-over of a person is a frame in which the set
  of cameras that have the person in view changes while at least one camera had and has the
  person in view (a camera joins, or one leaves while another keeps seeing him). An identity
  switch (the fused track matched to a person differs from the one last matched to him, as
  motmetrics counts it) is *at a hand-over* when it falls within ``window`` frames of one of
  that person's hand-overs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from barrierless.systems.covered_area import CellGeometry
from barrierless.systems.world_tracker import (
    HEAD_COLUMNS,
    WORLD_TRACK_COLUMNS,
    WorldTrackerState,
    reported_world_tracks,
    world_step,
)
from barrierless.verification.detection_metrics import IN_VIEW_VISIBLE_FRACTION
from barrierless.verification.zone_metrics import FrameRecord, ZoneGeometry, match_tracks

# Frames either side of a hand-over in which an identity switch counts as at the hand-over
# (15 frames: 0.5 s at 30 Hz, more than a tracker's coasting or confirmation takes).
HANDOVER_WINDOW_FRAMES = 15


@dataclasses.dataclass
class FusedFrame:
    """One frame-set of a cell with C cameras and N operators.

    Attributes:
        time: capture time, s.
        true_xy: (N, 2) true head (body axis) positions, world, m.
        true_height: (N,) true head-top heights, m.
        true_uv: (C, N, 2) each head's projected centre in each camera, px.
        visible_fraction: (C, N) visible share of each head disc in each camera's labels.
        radius_px: (C, N) projected head radius in each camera, px.
        heads: (M, 9) world heads of every camera (HEAD_COLUMNS of the world tracker).
        tracks: (T, 8) the fused tracker's reported tracks (WORLD_TRACK_COLUMNS).
    """

    time: float
    true_xy: np.ndarray
    true_height: np.ndarray
    true_uv: np.ndarray
    visible_fraction: np.ndarray
    radius_px: np.ndarray
    heads: np.ndarray
    tracks: np.ndarray

    @property
    def in_view(self) -> np.ndarray:
        """(C, N) bool: each head in view of each camera."""
        return np.asarray(self.visible_fraction) >= IN_VIEW_VISIBLE_FRACTION


def _record(
    frame: FusedFrame, camera: int | None, tracks, geometry, start_score: float = 0.0
) -> FrameRecord:
    """A FrameRecord of one camera's view (``camera``: its detections are its heads scoring at
    least ``start_score``) or of all (None) with ``tracks``."""
    tracks = np.asarray(tracks, dtype=float).reshape(-1, len(WORLD_TRACK_COLUMNS))
    n = len(frame.true_xy)
    if camera is None:
        visible = np.asarray(frame.visible_fraction).reshape(-1, n)
        best = np.argmax(visible, axis=0) if visible.size else np.zeros(n, int)
        pick = np.arange(n)
        in_view = frame.in_view.any(axis=0) if visible.size else np.zeros(n, bool)
        uv = np.asarray(frame.true_uv).reshape(-1, n, 2)[best, pick]
        fraction, radius = (
            visible[best, pick],
            np.asarray(frame.radius_px).reshape(-1, n)[best, pick],
        )
        detections = np.zeros((0, 3))
    else:
        in_view = frame.in_view[camera]
        uv = np.asarray(frame.true_uv)[camera]
        fraction = np.asarray(frame.visible_fraction)[camera]
        radius = np.asarray(frame.radius_px)[camera]
        heads = np.asarray(frame.heads).reshape(-1, len(HEAD_COLUMNS))
        detections = heads[(heads[:, 4] == camera) & (heads[:, 7] >= start_score), 5:8]
    return FrameRecord(
        time=frame.time,
        true_xy=np.asarray(frame.true_xy).reshape(-1, 2),
        true_zone=geometry.zones(frame.true_xy),
        in_view=np.asarray(in_view, dtype=bool),
        true_uv=np.asarray(uv).reshape(-1, 2),
        visible_fraction=np.asarray(fraction, dtype=float),
        radius_px=np.asarray(radius, dtype=float),
        detections=np.asarray(detections).reshape(-1, 3),
        track_ids=tracks[:, 0].astype(int),
        track_xy=tracks[:, 1:3].copy(),
        track_zone=geometry.zones(tracks[:, 1:3]),
        track_predicted=tracks[:, 4] > 0.5,
        true_height=np.asarray(frame.true_height, dtype=float),
        track_height=tracks[:, 3].copy(),
    )


def fused_record(frame: FusedFrame, geometry: ZoneGeometry) -> FrameRecord:
    """The fused view of a frame-set: in view of any camera, the fused tracks (no detections:
    a detection belongs to one camera, see :func:`camera_records`)."""
    return _record(frame, None, frame.tracks, geometry)


def camera_tracks(
    frames: list[FusedFrame],
    camera: int,
    *,
    config,
    cell: CellGeometry,
    period: float,
    start_score: float = 0.0,
) -> list[np.ndarray]:
    """Per frame, the tracks (WORLD_TRACK_COLUMNS) the world tracker makes of one camera's heads
    alone: ``cell`` cut to that camera's footprint, lost tracks not held (``lost_timeout`` 0).

    Args:
        frames: the frame-sets of one recording, in time order.
        camera: the camera's index.
        config: the world tracker's settings (WorldTrackerConfig).
        cell: the cell geometry of all cameras (its footprints are indexed by camera).
        period: the frame period, s.
        start_score: the world tracker's (heads under it only continue tracks; 0: off).
    """
    if not 0 <= camera < len(cell.footprints):
        raise ValueError(f"camera={camera!r} must index one of {len(cell.footprints)} footprints")
    alone = dataclasses.replace(cell, footprints=(cell.footprints[camera],))
    no_holding = dataclasses.replace(config, lost_timeout=0.0)
    state = WorldTrackerState(slot_ids=np.zeros(0, np.int64))
    out = []
    for frame in frames:
        heads = np.asarray(frame.heads).reshape(-1, len(HEAD_COLUMNS))
        own = heads[heads[:, 4] == camera]
        own[:, 4] = 0  # the one footprint of ``alone``
        state = world_step(state, own, period, no_holding, alone, start_score)
        out.append(reported_world_tracks(state, no_holding, alone))
    return out


def camera_records(
    frames: list[FusedFrame],
    camera: int,
    geometry: ZoneGeometry,
    *,
    config,
    cell: CellGeometry,
    period: float,
    start_score: float = 0.0,
) -> list[FrameRecord]:
    """One camera's FrameRecords: its detections (its heads scoring at least ``start_score``:
    those under it only continue tracks), and its own tracks (:func:`camera_tracks`), against
    the heads in its view."""
    tracks = camera_tracks(
        frames, camera, config=config, cell=cell, period=period, start_score=start_score
    )
    return [
        _record(f, camera, t, geometry, start_score) for f, t in zip(frames, tracks, strict=True)
    ]


def handover_metrics(
    frames: list[FusedFrame],
    records: list[FrameRecord],
    window: int = HANDOVER_WINDOW_FRAMES,
) -> dict:
    """Hand-overs between cameras and the identity switches at them (see the module).

    Args:
        frames: the frame-sets of one recording.
        records: their fused records (:func:`fused_record`), for the track matching.
        window: frames either side of a hand-over.

    Returns:
        ``handovers`` (events), ``people_handed_over`` (operators with at least one),
        ``id_switches`` (all, over in-view operators), ``id_switches_at_handovers`` and
        ``switches`` (a list of {operator, frame, time, from, to, at_handover}).
    """
    if len(frames) != len(records):
        raise ValueError(f"{len(frames)} frames but {len(records)} records")
    if not window >= 0:
        raise ValueError(f"window={window!r} must be >= 0")
    n = len(frames[0].true_xy) if frames else 0
    handover_frames: list[list[int]] = [[] for _ in range(n)]
    previous: list[frozenset | None] = [None] * n
    last_id: list[int | None] = [None] * n
    switches = []
    for t, (frame, record) in enumerate(zip(frames, records, strict=True)):
        in_view = frame.in_view.reshape(-1, n)
        track_of = dict(match_tracks(record))
        for i in range(n):
            seen_by = frozenset(np.flatnonzero(in_view[:, i]).tolist())
            if seen_by and previous[i] and seen_by != previous[i]:
                handover_frames[i].append(t)
            previous[i] = seen_by
            if not seen_by or i not in track_of:
                continue
            track_id = int(record.track_ids[track_of[i]])
            if last_id[i] is not None and track_id != last_id[i]:
                switches.append(
                    {
                        "operator": i,
                        "frame": t,
                        "time": float(frame.time),
                        "from": last_id[i],
                        "to": track_id,
                    }
                )
            last_id[i] = track_id
    for s in switches:
        s["at_handover"] = any(
            abs(s["frame"] - h) <= window for h in handover_frames[s["operator"]]
        )
    return {
        "handovers": int(sum(len(h) for h in handover_frames)),
        "people_handed_over": int(sum(1 for h in handover_frames if h)),
        "id_switches": len(switches),
        "id_switches_at_handovers": int(sum(s["at_handover"] for s in switches)),
        "window_frames": int(window),
        "switches": switches,
    }


# Shapes of the array fields of a FusedFrame, for fused_frame_from_json.
_FUSED_ARRAYS = {
    "true_xy": (-1, 2),
    "true_height": (-1,),
    "true_uv": None,  # (C, N, 2), reshaped with C from visible_fraction
    "visible_fraction": None,  # (C, N)
    "radius_px": None,
    "heads": (-1, len(HEAD_COLUMNS)),
    "tracks": (-1, len(WORLD_TRACK_COLUMNS)),
}


def fused_frame_to_json(frame: FusedFrame) -> dict:
    """A FusedFrame as plain JSON values, with its camera count."""
    out = {"time": float(frame.time), "cameras": int(np.asarray(frame.visible_fraction).shape[0])}
    for name in _FUSED_ARRAYS:
        out[name] = np.asarray(getattr(frame, name)).tolist()
    return out


def fused_frame_from_json(data: dict) -> FusedFrame:
    """The inverse of :func:`fused_frame_to_json`.

    Raises:
        KeyError, ValueError: a field is missing or has the wrong shape.
    """
    cameras = int(data["cameras"])
    n = len(data["true_xy"])
    shapes = {
        **_FUSED_ARRAYS,
        "true_uv": (cameras, n, 2),
        "visible_fraction": (cameras, n),
        "radius_px": (cameras, n),
    }
    values = {
        name: np.asarray(data[name], dtype=float).reshape(shape) for name, shape in shapes.items()
    }
    return FusedFrame(time=float(data["time"]), **values)
