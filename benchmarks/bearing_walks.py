"""The coverage issue's walk from every bearing: seen in every zone it enters, stopped in red?

An operator walks from 2.6 m out straight at the robot base at 1.6 m/s, stops at the table's
edge (0.24 m of body clearance beyond it, as (0, 0.64) is on the +y side), stands there and
walks back; one trial per bearing in 15 degree steps, on one built cell (TrialRunner). Per
bearing: the seen and the true zone sequence of the closest operator, the stops, the least
separation and whether a contact happened while the arm moved.

    python benchmarks/bearing_walks.py [--scenario covered_cell] [--step 15] [--duration 6.5]
        [--scenario_text TEXT] [--out FILE.json]
"""

import argparse
import json
import math
import time

import numpy as np

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner
from barrierless.scenario import Operator, PathPoint
from barrierless.scenario_loading import load_scenario
from barrierless.verification.metrics import summarize

# The table top's half sizes (models/table.urdf: 1.2 m x 0.8 m, centred under the base), m.
TABLE_HALF = (0.6, 0.4)
BODY_CLEARANCE = 0.24  # from the table's edge to the walker's axis, m ((0, 0.64) on +y)


def walker(bearing_deg: float) -> Operator:
    """The walk along one bearing (0 deg = +x, 90 deg = +y)."""
    d = np.array([math.cos(math.radians(bearing_deg)), math.sin(math.radians(bearing_deg))])
    to_edge = min(
        TABLE_HALF[0] / abs(d[0]) if abs(d[0]) > 1e-9 else math.inf,
        TABLE_HALF[1] / abs(d[1]) if abs(d[1]) > 1e-9 else math.inf,
    )
    start, end = 2.6 * d, (to_edge + BODY_CLEARANCE) * d
    return Operator(
        name=f"walker_{bearing_deg:g}",
        height=1.75,
        body_radius=0.22,
        start_time=0.5,
        path=[
            PathPoint(xy=[float(v) for v in start], speed=1.6),
            PathPoint(xy=[float(v) for v in end], speed=1.2, pause=3.0),
            PathPoint(xy=[float(v) for v in start]),
        ],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="covered_cell")
    parser.add_argument("--scenario_text", default="")
    parser.add_argument("--step", type=float, default=15.0)
    parser.add_argument("--duration", type=float, default=6.5)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario, scenario_text=args.scenario_text)
    runner = TrialRunner(build_cell(scenario, max_operators=1))
    rows = []
    for bearing in np.arange(0.0, 360.0, args.step):
        t0 = time.perf_counter()
        log = runner.run(operators=[walker(float(bearing))], duration=args.duration)
        log.scenario_name = args.scenario
        s = summarize(log)
        row = {
            "bearing_deg": float(bearing),
            "seen": s["closest_zone_sequence"],
            "true": s["closest_zone_sequence_true"],
            "seen_equals_true": s["closest_zone_sequence"] == s["closest_zone_sequence_true"],
            "stops": s["stops"],
            "min_separation_m": round(s["min_separation_m"], 3),
            "contact_while_moving": s["contact_while_moving"],
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    seen = [r for r in rows if r["seen_equals_true"]]
    red = [r for r in rows if "red" in r["true"]]
    stopped = [r for r in red if r["stops"] >= 1]
    safe = [r for r in rows if not r["contact_while_moving"]]
    print(
        f"{len(seen)}/{len(rows)} bearings seen in every zone they entered; "
        f"{len(stopped)}/{len(red)} of those entering red stopped; "
        f"{len(safe)}/{len(rows)} without moving contact; least separation "
        f"{min(r['min_separation_m'] for r in rows):.3f} m"
    )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
