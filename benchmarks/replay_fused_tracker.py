"""Replays the world tracker over the heads an `evaluate zones` run of the fused chain kept, as
the run's scenario sets it and with low-score continuation off, and prints both rows of counts.

A fused recording holds every head the locator gave (with continuation on, down to
`world_tracker.continue_score`) and the tracks the closed loop reported. Replaying
`world_step` on those heads reproduces the recorded tracks exactly (checked, and printed);
dropping the heads under the detector's threshold first gives what the tracker would have made
of the same frames without continuation. The arm's motion, which the tracks steer, is the
recording's in both, so the second row is the closed loop's only as far as the arm's motion
does not change what the cameras see (on seeds 728-733 it equalled the closed loop without
continuation in every count).

    python benchmarks/replay_fused_tracker.py out/eval_contB734
"""

import argparse
import dataclasses
import json
import pathlib

import numpy as np

from barrierless.diagrams.fused_perception import cell_geometry, fused_thresholds
from barrierless.diagrams.safety_controller import robot_model
from barrierless.scenario import camera_rate
from barrierless.scenario_loading import load_scenario
from barrierless.systems.world_tracker import (
    HEAD_COLUMNS,
    WorldTrackerState,
    reported_world_tracks,
    world_step,
)
from barrierless.verification.fused_eval import evaluate_fused_recordings
from barrierless.verification.fused_metrics import fused_frame_from_json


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=pathlib.Path, help="an `evaluate zones --out` folder")
    args = parser.parse_args()
    files = sorted((args.folder / "recordings").glob("fused_*.json"))
    if not files:
        raise SystemExit(f"{args.folder}/recordings: no fused recordings (fused_*.json)")
    # The run's scenario (its perception settings and cell; the operators are the recordings').
    scenario = load_scenario(str(args.folder / "scenario.yaml"), check=False)
    cell = cell_geometry(scenario, robot_model(scenario))
    config = scenario.perception_config.world_tracker
    period = 1.0 / camera_rate(scenario)[0]
    start_score = fused_thresholds(scenario)[1]
    threshold = scenario.perception_config.detector.score_threshold
    recordings = [
        [fused_frame_from_json(x) for x in json.loads(f.read_text())["frames"]] for f in files
    ]
    seeds = [int(f.stem.split("_")[-1]) for f in files]
    rows = {"as recorded": (start_score, 0.0), "continuation off": (0.0, threshold)}
    for name, (start, keep_from) in rows.items():
        replayed, same = [], True
        for frames in recordings:
            state, out = WorldTrackerState(slot_ids=np.zeros(0, np.int64)), []
            for frame in frames:
                heads = np.asarray(frame.heads).reshape(-1, len(HEAD_COLUMNS))
                state = world_step(
                    state, heads[heads[:, 7] >= keep_from], period, config, cell, start
                )
                tracks = reported_world_tracks(state, config, cell)
                same &= np.array_equal(tracks, frame.tracks)
                out.append(dataclasses.replace(frame, tracks=tracks))
            replayed.append(out)
        print(f"{name}: {_counts(evaluate_fused_recordings(replayed, scenario, seeds))}")
        if name == "as recorded":
            print(f"  the replay gives the recorded tracks exactly: {bool(same)}")


if __name__ == "__main__":
    main()
