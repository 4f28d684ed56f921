"""Every log array and verdict of a few verification trials, saved or compared bit for bit.

A change meant to make trials cheaper must leave their outputs as they were. This runs the
engine's trials (``engine.run_trial``'s draw and cell, with every signal logged where the engine
logs only the judged ones; the log before judgement) for the
perception x arm configurations below and trials ``0 .. --trials - 1`` of each (1-3 operators
as the sampler draws them), and either saves every array of each log and its verdict (``save``)
or compares them with a saved file (``compare``: exit status 1 on any difference, listed, for
float arrays with how many values differ and by at most how much).

    python benchmarks/trial_logs.py save FILE.npz [--trials 6] [--duration 5] [--seed 0]
        [--configurations NAME,NAME]
    python benchmarks/trial_logs.py compare FILE.npz [same options]

Run ``save`` at the commit before the change and ``compare`` after it, with the same options.
"""

import argparse
import json
import sys

import numpy as np

CONFIGURATIONS = {
    "surrogate_kinematic": "{perception: surrogate, cameras: [], station: {arm: kinematic}}",
    # The default cell: five cameras, the fused surrogate and the world tracker.
    "surrogate_kinematic_five_cameras": "{perception: surrogate, station: {arm: kinematic}}",
    # The same with the held-out fit: its per-person offsets.
    "heldout_surrogate_kinematic_five_cameras": "{perception: surrogate, station: {arm: "
    "kinematic}, perception_config: {surrogate: "
    "package://barrierless/perception_surrogate_heldout.json}}",
    "ground_truth_kinematic": "{perception: ground_truth, station: {arm: kinematic}}",
    # Avoidance mode: the replanner's conflict checks (and any detour) on the default cell.
    "avoidance_surrogate_kinematic_five_cameras": "{mode: avoidance, perception: surrogate, "
    "station: {arm: kinematic}}",
    "surrogate_dynamic": "{perception: surrogate, cameras: [], station: {arm: dynamic}}",
    "ground_truth_dynamic": "{perception: ground_truth, station: {arm: dynamic}}",
}


def trial_logs(
    trials: int, duration: float, seed: int, names: list[str] | None = None
) -> dict[str, np.ndarray]:
    """Name -> array: every log array, and the verdict as JSON text, of every trial (of the
    configurations ``names``, default all)."""
    from barrierless.scenario_loading import load_scenario
    from barrierless.verification import engine
    from barrierless.verification.judgement import judge_trial

    arrays: dict[str, np.ndarray] = {}
    for name, text in CONFIGURATIONS.items():
        if names is not None and name not in names:
            continue
        spec = engine.RunSpec.from_scenario(
            load_scenario("two_operators", scenario_text=text), seed=seed, duration=duration
        )
        for index in range(trials):
            one = engine.worker_cell(spec.scenario_yaml, slots=1, every_signal=True)
            trial = engine.draw_trial(
                spec, index, routine_period=one.routine_period, p_base_xy=one.p_WBase[:2]
            )
            worker = engine.worker_cell(
                spec.scenario_yaml, slots=len(trial.operators), every_signal=True
            )
            log = worker.runner.run(
                operators=trial.operators, seed=trial.noise_seed, duration=spec.duration
            )
            prefix = f"{name}/{index}/"
            for key, value in log.arrays().items():
                arrays[prefix + key] = value
            arrays[prefix + "min_separation"] = np.array(log.min_separation)
            arrays[prefix + "stop_count"] = np.array(log.stop_count)
            verdict = judge_trial(log, p_WBase=worker.p_WBase)
            arrays[prefix + "verdict"] = np.array(json.dumps(engine._json_ready(verdict)))
            print(f"{name} trial {index}: {len(trial.operators)} operator(s)", flush=True)
        engine.forget_cells()
    return arrays


def _differences(saved: dict, now: dict) -> list[str]:
    found = [f"{key}: missing now" for key in saved if key not in now]
    found += [f"{key}: not saved" for key in now if key not in saved]
    for key in saved.keys() & now.keys():
        a, b = np.asarray(saved[key]), np.asarray(now[key])
        same = a.shape == b.shape and a.dtype == b.dtype
        # Bit for bit (NaNs in the same places compare equal).
        if same and a.dtype.kind == "f":
            same = a.tobytes() == b.tobytes()
        elif same:
            same = bool(np.array_equal(a, b))
        if not same:
            found.append(f"{key}: differs{_how_much(a, b)}")
    return sorted(found)


def _how_much(a: np.ndarray, b: np.ndarray) -> str:
    """How a float array differs: in how many elements, by at most how much (where both are
    finite), and in how many one is NaN where the other is not."""
    if a.shape != b.shape or a.dtype.kind != "f" or b.dtype.kind != "f":
        return (
            f" (shape {a.shape} {a.dtype} against {b.shape} {b.dtype})"
            if a.shape != b.shape
            else ""
        )
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    finite = ~nan_a & ~nan_b
    changed = finite & (a != b)
    largest = float(np.max(np.abs(a[changed] - b[changed]))) if changed.any() else 0.0
    return f" in {int(changed.sum())} of {a.size} values, by at most {largest:.3g}" + (
        f"; NaN in one only: {int((nan_a != nan_b).sum())}" if (nan_a != nan_b).any() else ""
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("mode", choices=["save", "compare"])
    parser.add_argument("file")
    parser.add_argument("--trials", type=int, default=6)
    parser.add_argument("--duration", type=float, default=5.0, help="simulated s per trial")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--configurations",
        default=",".join(CONFIGURATIONS),
        help="comma-separated names among: " + ", ".join(CONFIGURATIONS) + " (default all)",
    )
    args = parser.parse_args()
    if args.trials < 1:
        parser.error(f"--trials={args.trials} must be >= 1")
    names = [n for n in args.configurations.split(",") if n]
    unknown = [n for n in names if n not in CONFIGURATIONS]
    if unknown or not names:
        parser.error(f"--configurations={args.configurations!r}: unknown {unknown}")
    now = trial_logs(args.trials, args.duration, args.seed, names)
    if args.mode == "save":
        np.savez(args.file, **now)
        print(f"saved {len(now)} arrays to {args.file}")
        return
    with np.load(args.file) as saved_file:
        # Only the configurations asked for: a file saved with more is compared in part.
        saved = {key: saved_file[key] for key in saved_file.files if key.split("/", 1)[0] in names}
    found = _differences(saved, now)
    print(f"{len(now)} arrays compared with {args.file}: {len(found)} differ")
    for line in found:
        print("  " + line)
    sys.exit(1 if found else 0)


if __name__ == "__main__":
    main()
