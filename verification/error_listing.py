"""Where a zone evaluation's errors are: every run of missed frames of a person, every ghost
track and every person seen in another zone than his own, one row each (pure functions on
per-frame records, tested on hand-built frames).

The zone table counts frame-operator pairs; a safety engineer asks which people were missed,
when and for how long, and what the false tracks were. Counted as the table counts
(`verification.zone_metrics`, rules 3-4): a *miss* is an in-view person matched to no track, a
*ghost* a reported track matched to nobody.

- A **missed run** is a person's consecutive frames of misses (a frame out of view, or seen,
  ends it). It is an *entry* when the person was out of every view in the frame before it (or
  it starts the recording): a track is reported only after its first matches, so people coming
  into view give such runs.
- A **ghost track** is a track id's ghost frames within a recording: how many, when, in which
  zones, how many within the match radius of some person's head (a second track on him:
  something carried or held), and how many the track was not measured in (coasting or held).
- A **confused person** is one seen in view in another zone than his own (a boundary
  confusion) in some frame: how many frames, of which kinds, his constant offset (the length
  of his mean head error over the frames he was followed in view) and the largest error in a
  confused frame. Where the offset is about the largest error, the confusions are his offset
  at a boundary, not scatter.
"""

from __future__ import annotations

import numpy as np

from barrierless.verification.zone_metrics import (
    MATCH_RADIUS_M,
    ZONES,
    FrameRecord,
    match_tracks,
    person_under,
)


def _zone_counts() -> dict[str, int]:
    return {zone: 0 for zone in ZONES}


def error_listing(recordings: list[list[FrameRecord]], seeds: list[int] | None = None) -> dict:
    """The missed runs, ghost tracks and confused people of several recordings (module
    docstring).

    Args:
        recordings: per recording, its frames in time order (one operator list throughout).
        seeds: each recording's seed (default: its index).

    Returns:
        ``{"missed_runs": [...], "ghost_tracks": [...], "confused_people": [...],
        "summary": {...}}``. A missed run: seed, person (the operator's index), first_frame,
        last_frame, time_s (of its first frame), frames, zones (frames per true zone), entry
        (bool), nearest_person_m (the least distance to another operator over the run; None
        with nobody else). A ghost track: seed,
        track_id, first_frame, last_frame, time_s, frames, zones (per seen zone), on_a_person,
        unseen. A confused person: seed, person, followed_frames (matched in view),
        confused_frames, kinds ("<true> seen <seen>": frames), offset_m,
        largest_error_confused_m. The summary: missed pairs and runs, those at entry, ghost
        pairs and tracks, confused pairs and people.
    """
    seeds = list(range(len(recordings))) if seeds is None else list(seeds)
    runs: list[dict] = []
    ghosts: list[dict] = []
    confused: list[dict] = []
    for seed, frames in zip(seeds, recordings, strict=True):
        open_runs: dict[int, dict] = {}
        closed: list[dict] = []
        tracks: dict[int, dict] = {}
        errors: dict[int, list[np.ndarray]] = {}
        confusions: dict[int, dict] = {}
        for k, r in enumerate(frames):
            matches = match_tracks(r)
            track_of = dict(matches)
            matched = {j for _, j in matches}
            xy = np.asarray(r.true_xy, dtype=float).reshape(-1, 2)
            for i, j in matches:
                if not r.in_view[i]:
                    continue
                error = np.asarray(r.track_xy[j], dtype=float) - xy[i]
                errors.setdefault(i, []).append(error)
                if r.track_zone[j] != r.true_zone[i]:
                    c = confusions.setdefault(i, {"frames": 0, "kinds": {}, "largest_m": 0.0})
                    kind = f"{r.true_zone[i]} seen {r.track_zone[j]}"
                    c["frames"] += 1
                    c["kinds"][kind] = c["kinds"].get(kind, 0) + 1
                    c["largest_m"] = max(c["largest_m"], float(np.linalg.norm(error)))
            for i in range(len(xy)):
                if not (r.in_view[i] and i not in track_of):
                    if i in open_runs:
                        closed.append(open_runs.pop(i))
                    continue
                run = open_runs.get(i)
                if run is None:
                    entry = k == 0 or not bool(frames[k - 1].in_view[i])
                    run = {
                        "seed": seed,
                        "person": i,
                        "first_frame": k,
                        "last_frame": k,
                        "time_s": float(r.time),
                        "frames": 0,
                        "zones": _zone_counts(),
                        "entry": entry,
                        "nearest_person_m": None,
                    }
                    open_runs[i] = run
                run["frames"] += 1
                run["last_frame"] = k
                run["zones"][r.true_zone[i]] += 1
                others = np.delete(xy, i, axis=0)
                if len(others):
                    d = float(np.min(np.linalg.norm(others - xy[i], axis=1)))
                    best = run["nearest_person_m"]
                    run["nearest_person_m"] = d if best is None else min(best, d)
            for j in range(len(r.track_xy)):
                if j in matched:
                    continue
                tid = int(r.track_ids[j])
                ghost = tracks.setdefault(
                    tid,
                    {
                        "seed": seed,
                        "track_id": tid,
                        "first_frame": k,
                        "last_frame": k,
                        "time_s": float(r.time),
                        "frames": 0,
                        "zones": _zone_counts(),
                        "on_a_person": 0,
                        "unseen": 0,
                    },
                )
                ghost["frames"] += 1
                ghost["last_frame"] = k
                ghost["zones"][r.track_zone[j]] += 1
                ghost["on_a_person"] += int(person_under(r, j) is not None)
                ghost["unseen"] += int(bool(r.track_predicted[j]))
        runs.extend(
            sorted(
                [*closed, *open_runs.values()],
                key=lambda run: (run["first_frame"], run["person"]),
            )
        )
        ghosts.extend(tracks.values())
        for i, c in sorted(confusions.items()):
            e = np.asarray(errors[i])
            confused.append(
                {
                    "seed": seed,
                    "person": i,
                    "followed_frames": len(e),
                    "confused_frames": c["frames"],
                    "kinds": c["kinds"],
                    "offset_m": float(np.linalg.norm(e.mean(axis=0))),
                    "largest_error_confused_m": c["largest_m"],
                }
            )
    summary = {
        "missed_pairs": sum(run["frames"] for run in runs),
        "missed_runs": len(runs),
        "missed_pairs_at_entry": sum(run["frames"] for run in runs if run["entry"]),
        "missed_runs_at_entry": sum(1 for run in runs if run["entry"]),
        "ghost_pairs": sum(g["frames"] for g in ghosts),
        "ghost_tracks": len(ghosts),
        "confused_pairs": sum(c["confused_frames"] for c in confused),
        "confused_people": len(confused),
    }
    return {
        "missed_runs": runs,
        "ghost_tracks": ghosts,
        "confused_people": confused,
        "summary": summary,
    }


def _zones_text(zones: dict[str, int]) -> str:
    return ", ".join(f"{zone} {n}" for zone, n in zones.items() if n) or "-"


def error_listing_markdown(listing: dict) -> str:
    """errors.md: the summary, then one table row per missed run, per ghost track and per
    confused person."""
    s = listing["summary"]
    lines = [
        "# Where the errors are",
        "",
        f"Missed pairs: {s['missed_pairs']} in {s['missed_runs']} runs; at a person's entry "
        f"into view {s['missed_pairs_at_entry']} in {s['missed_runs_at_entry']} runs. Ghost "
        f"pairs: {s['ghost_pairs']} in {s['ghost_tracks']} tracks. Zone confusions: "
        f"{s['confused_pairs']} pairs of {s['confused_people']} people.",
        "",
        "## Missed runs",
        "",
        "| seed | person | frames | time (s) | length | true zones | entry | nearest other person |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for run in listing["missed_runs"]:
        near = run["nearest_person_m"]
        lines.append(
            f"| {run['seed']} | {run['person']} | {run['first_frame']}-{run['last_frame']} | "
            f"{run['time_s']:.2f} | {run['frames']} | {_zones_text(run['zones'])} | "
            f"{'yes' if run['entry'] else 'no'} | {'-' if near is None else f'{near:.2f} m'} |"
        )
    lines += [
        "",
        "## Ghost tracks",
        "",
        f"| seed | track | frames | time (s) | length | seen zones | within {MATCH_RADIUS_M} m "
        "of a person | not measured (coasting or held) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for g in listing["ghost_tracks"]:
        lines.append(
            f"| {g['seed']} | {g['track_id']} | {g['first_frame']}-{g['last_frame']} | "
            f"{g['time_s']:.2f} | {g['frames']} | {_zones_text(g['zones'])} | "
            f"{g['on_a_person']} | {g['unseen']} |"
        )
    lines += [
        "",
        "## Zone confusions by person",
        "",
        "| seed | person | frames followed | confused | kinds | his constant offset | "
        "largest error when confused |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in listing["confused_people"]:
        kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(c["kinds"].items()))
        lines.append(
            f"| {c['seed']} | {c['person']} | {c['followed_frames']} | {c['confused_frames']} "
            f"| {kinds} | {100 * c['offset_m']:.2f} cm | "
            f"{100 * c['largest_error_confused_m']:.2f} cm |"
        )
    return "\n".join(lines) + "\n"
