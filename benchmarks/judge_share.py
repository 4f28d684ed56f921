"""How much of a verification trial the judge's geometry costs, and how much of it a verdict needs.

Runs the engine's trials (``engine.run_trial(..., judge="monitor")``) of the default cell (five
cameras, the fused surrogate, kinematic arm, 10 s) on one set of built cells, alternating trial
by trial (the engine's default now judges this cell after its runs, ``bench_judge.py``):

- real: the separation monitor in the loop (its SceneGraph distance query every
  control step, and the pose update the query triggers: the arm's forward kinematics and the
  operators' frame poses);
- stand-in: the monitor's search replaced by a constant (its callback still runs and reads its
  ports), so no pose update and no query happen. The verdicts are then wrong; only the time
  counts: the most that judging with less geometry a step could save.

Then, on the real trials' logs, the share of samples at which a verdict needs the exact
distance if bounds within ``--slack`` of it were known at every sample (from cheap geometry:
bounding spheres, forward kinematics of the whole log at once). With a lower bound only: the
moving samples whose separation may lie below S_p(t) (d < S_p + slack: the protective-
separation property) and the samples within the slack of the least separation. With a lower and
an upper bound: only the moving samples where S_p(t) lies within the slack of the separation
(which side of S_p, the property's question, is open there), those within the slack of the
least margin (separation - S_p over the moving samples) and of the least separation. And the
share of samples at which the arm's joints and the operators' states equal the previous
sample's (the distance is then the same). CPU
seconds (``time.process_time``); absolute figures depend on the machine.

    python benchmarks/judge_share.py [--trials 16] [--duration 10]
"""

import time

import numpy as np
from default_cell import built_spec, trial_parser

from barrierless.systems import separation
from barrierless.verification import engine, judgement


def main() -> None:
    parser = trial_parser(__doc__, trials=16)
    parser.add_argument("--slack", type=float, nargs="+", default=[0.05, 0.1, 0.2], help="m")
    args = parser.parse_args()
    # The monitor's cells (judge="monitor"; the engine now judges this cell after its runs,
    # where no monitor runs), built before the timing.
    spec = built_spec(args.duration, judges=("monitor",))
    real_search = separation.SeparationMonitor.current_separation
    real_check = judgement.protective_separation_check
    real_judge = engine.judge_trial
    logged, unchanged = [], []

    def stand_in(self, query_object, context=None):
        return 1.0, 0

    def keeping(times, distances, S_p, arm_v):
        logged.append(
            (np.array(distances, float), np.array(S_p, float), judgement.is_moving(arm_v))
        )
        return real_check(times, distances, S_p, arm_v)

    def judging(log, **kwargs):
        # Samples whose arm joints and operator states equal the previous sample's.
        q = np.asarray(log.arm_q)
        states = np.asarray(log.operator_states).reshape(len(q), -1)
        same = np.all(q[1:] == q[:-1], axis=1) & np.all(states[1:] == states[:-1], axis=1)
        unchanged.append(float(np.mean(same)) if len(same) else 0.0)
        return real_judge(log, **kwargs)

    seconds: dict[str, list[float]] = {"real": [], "stand-in": []}
    try:
        for i in range(args.trials):
            for name in list(seconds)[:: 1 if i % 2 else -1]:
                # Looked up when called: the same built cells run either.
                separation.SeparationMonitor.current_separation = (
                    real_search if name == "real" else stand_in
                )
                judgement.protective_separation_check = keeping if name == "real" else real_check
                engine.judge_trial = judging if name == "real" else real_judge
                start = time.process_time()
                engine.run_trial(spec, i, judge="monitor")
                seconds[name].append(time.process_time() - start)
    finally:
        separation.SeparationMonitor.current_separation = real_search
        judgement.protective_separation_check = real_check
        engine.judge_trial = real_judge
        engine.forget_cells()
    for name, values in seconds.items():
        print(f"{name:10s} {np.mean(values):.3f} s of CPU a {args.duration:g} s trial")
    ratio = np.sum(seconds["real"]) / np.sum(seconds["stand-in"])
    print(f"real / stand-in: {ratio:.2f}x (the judge's geometry: {1 - 1 / ratio:.0%} of a trial)")
    for slack in args.slack:
        lower, both = [], []
        for d, S_p, moving in logged:
            near_least = d <= d.min() + slack
            lower.append(np.mean((moving & (d < S_p + slack)) | near_least))
            margin = np.where(moving, d - S_p, np.inf)
            near_margin = moving & (margin <= margin.min() + slack)
            both.append(np.mean((moving & (np.abs(d - S_p) < slack)) | near_margin | near_least))
        print(
            f"bounds within {slack:g} m: exact distances needed at {np.mean(lower):.1%} of the "
            f"samples with a lower bound (per trial at most {np.max(lower):.1%}), "
            f"{np.mean(both):.1%} with both bounds (at most {np.max(both):.1%})"
        )
    print(
        f"arm and operators unchanged since the previous sample: {np.mean(unchanged):.1%} of the "
        f"samples (per trial at most {np.max(unchanged):.1%})"
    )


if __name__ == "__main__":
    main()
