"""How much of a verification trial the perception side costs: the most compiling it could give.

Runs the engine's trials (``engine.run_trial``) of the default cell (five cameras, the fused
surrogate and the world tracker, kinematic arm, 10 s) on two sets of built cells in one
process, alternating trial by trial:

- real: the cells as the engine builds them;
- stand-ins: the same cells with the fused surrogate's heads replaced by an empty array and
  the world tracker's step by keeping its state (the systems' callbacks still run: reading
  their ports and state costs what it did). Nobody is seen, so the zones stay clear and the
  arm never stops: what is left is the cost of everything but perception (the judge, the
  trajectory source, the supervisor, the operators, Drake's stepping).

It prints the CPU seconds a trial of each (``time.process_time``: what another process does
on the other core matters less) and their ratio: the most that making the perception side free
(e.g. compiled) could speed a trial up. Absolute figures depend on the machine.

    python benchmarks/perception_share.py [--trials 12] [--duration 10]
"""

import time

import numpy as np
from default_cell import built_spec, trial_parser

from barrierless.systems import fused_surrogate, world_tracker
from barrierless.verification import engine


def main() -> None:
    parser = trial_parser(__doc__, trials=12)
    args = parser.parse_args()
    spec = built_spec(args.duration)  # the cells built before the timing
    empty = np.zeros((0, len(world_tracker.HEAD_COLUMNS)))
    real = (fused_surrogate.SurrogateHeads.heads_of, world_tracker.world_step)
    stand_ins = (lambda self, truth, seed, frame: empty, lambda previous, *args: previous)
    seconds: dict[str, list[float]] = {"real": [], "stand-ins": []}
    try:
        for i in range(args.trials):
            for name in list(seconds)[:: 1 if i % 2 else -1]:
                heads, step = real if name == "real" else stand_ins
                # Both are looked up when called: the same built cells run either.
                fused_surrogate.SurrogateHeads.heads_of, world_tracker.world_step = heads, step
                start = time.process_time()
                engine.run_trial(spec, i)
                seconds[name].append(time.process_time() - start)
    finally:
        fused_surrogate.SurrogateHeads.heads_of, world_tracker.world_step = real
        engine.forget_cells()
    for name, values in seconds.items():
        print(f"{name:10s} {np.mean(values):.3f} s of CPU a {args.duration:g} s trial")
    ratio = np.sum(seconds["real"]) / np.sum(seconds["stand-ins"])
    print(f"real / stand-ins: {ratio:.2f}x (perception's share {1 - 1 / ratio:.0%})")


if __name__ == "__main__":
    main()
