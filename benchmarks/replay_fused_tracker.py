"""Replays the world tracker over the heads an `evaluate zones` run of the fused chain kept, as
the run's scenario sets it, with low-score continuation off, and (``--scenario-text``) with other
world tracker settings, and prints each row of counts.

A fused recording holds every head the locator gave (with continuation on, down to
`world_tracker.continue_score`) and the tracks the closed loop reported. Replaying
`world_step` on those heads reproduces the recorded tracks exactly (checked, and printed);
dropping the heads under the detector's threshold first gives what the tracker would have made
of the same frames without continuation. The arm's motion, which the tracks steer, is the
recording's in every row, so another row is the closed loop's only as far as the arm's motion
does not change what the cameras see: the script counts the frame-sets whose reported tracks
differ from the recorded ones, and those in which the zone of the track nearest the robot
differs (what the static mode's supervisor sets the speed from; green and none both run at
full speed: where no change goes beyond those two, the static-mode replay is the closed loop).

    python benchmarks/replay_fused_tracker.py out/eval_contB734
    python benchmarks/replay_fused_tracker.py out/eval_fused20_746 \\
        --scenario-text "{perception_config: {world_tracker: {entry_min_hits: 1}}}" \\
        --out out/eval_fused20_746_replayed
"""

import argparse
import dataclasses
import json
import pathlib

import numpy as np

from barrierless.diagrams.fused_perception import cell_geometry, fused_thresholds
from barrierless.diagrams.safety_controller import robot_model
from barrierless.scenario import camera_rate, scenario_ssm
from barrierless.scenario_loading import load_scenario
from barrierless.systems.world_tracker import (
    HEAD_COLUMNS,
    WorldTrackerState,
    reported_world_tracks,
    validate_world_tracker_config,
    world_step,
)
from barrierless.verification.error_listing import error_listing_markdown
from barrierless.verification.fused_eval import evaluate_fused_recordings, fused_markdown_table
from barrierless.verification.fused_metrics import fused_frame_from_json
from barrierless.verification.zone_metrics import ZoneGeometry


def _counts(metrics: dict) -> dict:
    fused = metrics["fused"]
    matrix = fused["confusion_matrix"]["rows_true_columns_predicted"]
    return {
        "pairs": fused["pairs"],
        "misses green/yellow/red": [matrix[i][3] for i in range(3)],
        "ghosts green/yellow/red": matrix[3][:3],
        "MOTA %": round(100 * fused["tracking"]["mota"], 2),
        "IDF1 %": round(100 * fused["tracking"]["idf1"], 2),
        "identity switches": fused["tracking"]["id_switches"],
    }


def _replay(recordings, scenario, cell, keep_from: float) -> tuple[list, bool]:
    """The recordings with the tracks `world_step` makes of their heads scoring >= keep_from,
    and whether those equal the recorded tracks in every frame-set."""
    config = scenario.perception_config.world_tracker
    period = 1.0 / camera_rate(scenario)[0]
    start_score = fused_thresholds(scenario)[1]
    replayed, same = [], True
    for frames in recordings:
        state, out = WorldTrackerState(slot_ids=np.zeros(0, np.int64)), []
        for frame in frames:
            heads = np.asarray(frame.heads).reshape(-1, len(HEAD_COLUMNS))
            state = world_step(
                state, heads[heads[:, 7] >= keep_from], period, config, cell, start_score
            )
            tracks = reported_world_tracks(state, config, cell)
            same &= np.array_equal(tracks, frame.tracks)
            out.append(dataclasses.replace(frame, tracks=tracks))
        replayed.append(out)
    return replayed, bool(same)


def _closest_zone(tracks: np.ndarray, geometry: ZoneGeometry) -> str:
    """The zone of the reported track nearest the robot ("none" without one): what the static
    mode's supervisor sets the speed from."""
    tracks = np.asarray(tracks, dtype=float).reshape(-1, 8)
    zones = set(geometry.zones(tracks[:, 1:3])) if len(tracks) else set()
    return next((z for z in ("red", "yellow", "green") if z in zones), "none")


def _differences(recordings, replayed, geometry: ZoneGeometry) -> dict:
    """Frame-sets whose reported tracks differ from the recorded ones, and those whose closest
    track's zone differs (recorded -> replayed: counts)."""
    frames, changes = 0, {}
    for recorded, again in zip(recordings, replayed, strict=True):
        for a, b in zip(recorded, again, strict=True):
            if np.array_equal(a.tracks, b.tracks):
                continue
            frames += 1
            za, zb = _closest_zone(a.tracks, geometry), _closest_zone(b.tracks, geometry)
            if za != zb:
                changes[f"{za} -> {zb}"] = changes.get(f"{za} -> {zb}", 0) + 1
    return {"frame-sets with other tracks": frames, "closest zone changed": changes}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("folder", type=pathlib.Path, help="an `evaluate zones --out` folder")
    parser.add_argument(
        "--scenario-text",
        default="",
        help="YAML applied to the run's scenario for a third row (its world tracker settings: "
        "the heads are the recording's), e.g. "
        '"{perception_config: {world_tracker: {entry_min_hits: 1}}}"',
    )
    parser.add_argument(
        "--out",
        type=pathlib.Path,
        help="write that row's (else the recorded row's) fused_table.md, errors.md and "
        "fused_metrics.json here",
    )
    args = parser.parse_args()
    files = sorted((args.folder / "recordings").glob("fused_*.json"))
    if not files:
        raise SystemExit(f"{args.folder}/recordings: no fused recordings (fused_*.json)")
    # The run's scenario (its perception settings and cell; the operators are the recordings'),
    # unchecked: its walks may start off the floor. Settings it lacks (written by older code)
    # take today's defaults: the first row's check says whether that replays the recording.
    scenario = load_scenario(str(args.folder / "scenario.yaml"), check=False)
    cell = cell_geometry(scenario, robot_model(scenario))
    ssm = scenario_ssm(scenario)
    geometry = ZoneGeometry(p_WBase_xy=cell.p_WBase_xy, S_a=ssm.S_a_m, S_b=ssm.S_b_m)
    threshold = scenario.perception_config.detector.score_threshold
    recordings = [
        [fused_frame_from_json(x) for x in json.loads(f.read_text())["frames"]] for f in files
    ]
    seeds = [int(f.stem.split("_")[-1]) for f in files]
    rows = {"as recorded": (scenario, 0.0), "continuation off": (scenario, threshold)}
    if args.scenario_text:
        try:
            other = load_scenario(
                str(args.folder / "scenario.yaml"), scenario_text=args.scenario_text, check=False
            )
            validate_world_tracker_config(other.perception_config.world_tracker)
        except ValueError as e:  # a ScenarioError names the field and value
            raise SystemExit(f"--scenario-text: {e}") from None
        rows[f"with {args.scenario_text}"] = (other, 0.0)
    written = list(rows)[-1] if args.scenario_text else "as recorded"
    for name, (row_scenario, keep_from) in rows.items():
        replayed, same = _replay(recordings, row_scenario, cell, keep_from)
        metrics = evaluate_fused_recordings(replayed, row_scenario, seeds)
        print(f"{name}: {_counts(metrics)}")
        if name == "as recorded":
            print(f"  the replay gives the recorded tracks exactly: {same}")
        else:
            print(f"  against the recorded tracks: {_differences(recordings, replayed, geometry)}")
        if args.out is not None and name == written:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "fused_table.md").write_text(fused_markdown_table(metrics))
            (args.out / "errors.md").write_text(error_listing_markdown(metrics["fused"]["errors"]))
            (args.out / "fused_metrics.json").write_text(json.dumps(metrics, indent=1))
            print(f"  written: {args.out}")


if __name__ == "__main__":
    main()
