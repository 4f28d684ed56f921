"""How much of the held-out zone confusions each person's own position offset makes, and where
that offset comes from: an analysis of `evaluate zones --family heldout_noise` recordings.

For every person of every recording (the frames where a reported, not coasting, track is matched
to him), the mean of the seen-minus-true head position is his *offset*. The script counts the
zone confusions of those frames three ways, with the zones of the scenario the recordings were
made with (`ZoneGeometry`, as the allowance table uses them):

- as seen (the strict table's pairs of matched tracks);
- with each person's offset taken off the seen positions (what is left is the frame-to-frame
  scatter);
- with the true positions moved by the offset alone (the offset without the scatter).

Then it splits the offsets by the held-out person each operator was dressed as
(`operator_person`: headwear, head pitch, bend; the head keeps one world yaw all trial long),
into the component along the head's facing direction and across it.

    python benchmarks/person_offsets.py out/eval_fresh620_c25 [more evaluation folders]
"""

import argparse
import collections
import json
import math
import pathlib

import numpy as np

from barrierless.diagrams.station import operator_shapes
from barrierless.scenario_loading import load_scenario
from barrierless.verification.heldout.bodies import operator_person
from barrierless.verification.perception_eval import zone_geometry
from barrierless.verification.surrogate_fit import load_recordings
from barrierless.verification.zone_metrics import match_tracks

_MIN_FRAMES = 30  # a person seen in fewer matched frames has no offset worth the name


def _recording_scenarios(folder: pathlib.Path) -> list:
    """The scenario of each recording, in the order load_recordings gives them."""
    scenarios = []
    for path in sorted((folder / "recordings").glob("*.json")):
        text = json.loads(path.read_text())["scenario"]
        scenarios.append(load_scenario(str(folder / "scenario.yaml"), scenario_text=text))
    return scenarios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=pathlib.Path, help="evaluate zones folders")
    args = parser.parse_args()
    counts = collections.Counter()
    people = []
    for folder in args.folders:
        recordings = load_recordings(folder)
        scenarios = _recording_scenarios(folder)
        if len(scenarios) != len(recordings):
            raise SystemExit(f"{folder}: {len(recordings)} recordings, {len(scenarios)} files")
        for records, scenario in zip(recordings, scenarios, strict=True):
            geometry = zone_geometry(scenario)
            shapes = operator_shapes(scenario)
            seen = collections.defaultdict(list)
            for record in records:
                for i, j in match_tracks(record):
                    if not record.track_predicted[j]:
                        seen[i].append((record.true_xy[i], record.track_xy[j]))
            for i, pairs in seen.items():
                true_xy = np.array([t for t, _ in pairs])
                seen_xy = np.array([s for _, s in pairs])
                offset = (seen_xy - true_xy).mean(axis=0)
                zones = geometry.zones(true_xy)
                for name, xy in (
                    ("as seen", seen_xy),
                    ("offset taken off", seen_xy - offset),
                    ("offset alone", true_xy + offset),
                ):
                    counts[name] += sum(
                        a != b for a, b in zip(zones, geometry.zones(xy), strict=True)
                    )
                counts["pairs"] += len(pairs)
                if len(pairs) < _MIN_FRAMES:
                    continue
                person, yaw = operator_person(shapes[i], i)
                forward = offset[0] * math.cos(yaw) + offset[1] * math.sin(yaw)
                across = -offset[0] * math.sin(yaw) + offset[1] * math.cos(yaw)
                people.append((person.headwear, forward, across, float(np.hypot(*offset))))
    print(f"matched, reported pairs: {counts['pairs']}")
    for name in ("as seen", "offset taken off", "offset alone"):
        print(f"  zone confusions {name:17s}: {counts[name]}")
    print(f"people seen in >= {_MIN_FRAMES} frames: {len(people)}")
    print("| headwear | people | along the facing direction, mean (sd) cm | across, mean (sd) cm |")
    print("|---|---|---|---|")
    groups = collections.defaultdict(list)
    for wear, forward, across, _ in people:
        groups[wear].append((forward, across))
    groups["all"] = [(f, a) for _, f, a, _ in people]
    for wear, values in sorted(groups.items(), key=lambda kv: (kv[0] == "all", kv[0])):
        v = 100 * np.array(values)
        print(
            f"| {wear} | {len(v)} | {v[:, 0].mean():+.2f} ({v[:, 0].std():.2f}) | "
            f"{v[:, 1].mean():+.2f} ({v[:, 1].std():.2f}) |"
        )
    magnitude = 100 * np.array([m for *_, m in people])
    print(f"mean |offset| {magnitude.mean():.2f} cm, largest {magnitude.max():.2f} cm")


if __name__ == "__main__":
    main()
