"""The trial judge after the run against the separation monitor in the loop, on the same trials.

Runs the engine's trials (``engine.run_trial``) of the default cell (five cameras, the fused
surrogate, kinematic arm, 10 s) both ways, alternating trial by trial on cells built before the
timing: ``monitor``, the SeparationMonitor's SceneGraph query every control step (the baseline);
``after``, no monitor in the cell and the trial judge after the run (``diagrams.trial_judge``:
bounds at every sample, SceneGraph's exact distance where the verdict needs it). Prints the CPU
seconds a trial each way (``time.process_time``; absolute figures depend on the machine, the
ratio less), their ratio and its paired median, how many verdicts are equal in every field, and
how many exact distances the judge asked for per trial.

    python benchmarks/bench_judge.py [--trials 20] [--duration 10]
"""

import time

import numpy as np
from default_cell import built_spec, trial_parser

from barrierless.diagrams import trial_judge
from barrierless.verification import engine


def main() -> None:
    args = trial_parser(__doc__, trials=20).parse_args()
    # Both ways' cells built before the timing.
    spec = built_spec(args.duration, judges=("monitor", "after"))
    real_exact = trial_judge.TrialJudge.exact
    queries: list[int] = []

    def counting(self, *a, **k):
        queries[-1] += 1
        return real_exact(self, *a, **k)

    seconds: dict[str, list[float]] = {"monitor": [], "after": []}
    verdicts: dict[str, list[dict]] = {"monitor": [], "after": []}
    samples = int(round(args.duration / spec.scenario().rates.control_period)) + 1
    trial_judge.TrialJudge.exact = counting
    try:
        for i in range(args.trials):
            queries.append(0)
            for judge in list(seconds)[:: 1 if i % 2 else -1]:
                start = time.process_time()
                result = engine.run_trial(spec, i, judge=judge)
                seconds[judge].append(time.process_time() - start)
                verdicts[judge].append(result["verdict"])
    finally:
        trial_judge.TrialJudge.exact = real_exact
        engine.forget_cells()
    for judge, values in seconds.items():
        print(f"{judge:8s} {np.mean(values):.3f} s of CPU a {args.duration:g} s trial")
    monitor, after = np.array(seconds["monitor"]), np.array(seconds["after"])
    print(
        f"monitor / after: {monitor.sum() / after.sum():.2f}x (paired median "
        f"{np.median(monitor / after):.2f}x); {1 / after.mean():.1f} trials/s on one core"
    )
    equal = sum(a == b for a, b in zip(verdicts["monitor"], verdicts["after"], strict=True))
    print(f"verdicts equal in every field: {equal} of {args.trials}")
    q = np.array(queries)
    print(
        f"exact distances per trial: mean {q.mean():.0f}, at most {q.max()} "
        f"({q.mean() / samples:.1%} of the {samples} samples)"
    )


if __name__ == "__main__":
    main()
