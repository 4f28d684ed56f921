"""Perception split by what each person was doing: standing, going down or up, or down
(crouching), from the recordings' true head-top heights (``FrameRecord.true_height``).

A person's pair (an in-view person in a frame) is *moving* when his true head top differs from
the frame before, *down* when it stays more than :data:`DOWN_BELOW_M` under the highest it
reaches in the recording (his standing height), *standing* otherwise. Per kind: the pairs,
those a reported track matched (``zone_metrics.match_tracks``), and the matched ones'
horizontal and head-top height errors.
"""

from __future__ import annotations

import numpy as np

from barrierless.verification.zone_metrics import FrameRecord, match_tracks

POSTURES = ("standing", "moving", "down")
# A head top this far under the person's highest in the recording is down, m.
DOWN_BELOW_M = 0.05
# Head tops that differ by less than this from one frame to the next stand still, m.
_STILL_M = 1e-6


def _kind(height: float, before: float, top: float) -> str:
    if abs(height - before) > _STILL_M:
        return "moving"
    return "down" if height < top - DOWN_BELOW_M else "standing"


def posture_split(recordings: list[list[FrameRecord]]) -> dict | None:
    """Per posture (:data:`POSTURES`): ``pairs``, ``found`` (matched to a track), ``recall``,
    ``horizontal_p95_m``, ``height_error_mean_m`` (estimated minus true head top) and
    ``height_error_p95_m`` (of its size); None if a recording lacks true heights."""
    found = {kind: {"pairs": 0, "found": 0, "horizontal": [], "height": []} for kind in POSTURES}
    for records in recordings:
        if not records:
            continue
        if any(r.true_height is None for r in records):
            return None
        heights = np.array([r.true_height for r in records], dtype=float)
        top = heights.max(axis=0)
        for k, r in enumerate(records):
            track_of = dict(match_tracks(r))
            for i in np.flatnonzero(r.in_view):
                entry = found[_kind(heights[k, i], heights[max(k - 1, 0), i], top[i])]
                entry["pairs"] += 1
                j = track_of.get(int(i))
                if j is None:
                    continue
                entry["found"] += 1
                entry["horizontal"].append(float(np.linalg.norm(r.true_xy[i] - r.track_xy[j])))
                if r.track_height is not None:
                    entry["height"].append(float(r.track_height[j] - r.true_height[i]))
    split = {}
    for kind, entry in found.items():
        horizontal, height = np.array(entry["horizontal"]), np.array(entry["height"])
        split[kind] = {
            "pairs": entry["pairs"],
            "found": entry["found"],
            "recall": entry["found"] / entry["pairs"] if entry["pairs"] else float("nan"),
            "horizontal_p95_m": float(np.percentile(horizontal, 95)) if horizontal.size else None,
            "height_error_mean_m": float(height.mean()) if height.size else None,
            "height_error_p95_m": float(np.percentile(np.abs(height), 95)) if height.size else None,
        }
    return split


def posture_line(split: dict | None) -> str:
    """One line of the split, for a summary; empty when nobody went down or up."""
    if not split or not (split["moving"]["pairs"] or split["down"]["pairs"]):
        return ""
    parts = []
    for kind in POSTURES:
        s = split[kind]
        if not s["pairs"]:
            continue
        text = f"{kind} {s['found']} of {s['pairs']} found ({100 * s['recall']:.2f} %)"
        if s["horizontal_p95_m"] is not None:
            text += f", p95 error {100 * s['horizontal_p95_m']:.2f} cm"
        parts.append(text)
    return "people by posture: " + "; ".join(parts)
