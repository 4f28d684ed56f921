"""Trials per second of `barrierless verify`'s engine, against a rebuild-per-trial baseline.

All in one run, on the same sampled trials (the default cell, two_operators' pick-and-place
routine, ground-truth perception, 10 s trials drawn by the sampler from seed 0):

- rebuild-each: ``simulate()`` builds the cell (plant, inverse kinematics, toppra) for every
  trial, then the trial is judged; dynamic arm;
- build-once, dynamic arm: the engine in one process (one build, then a Context reset a trial);
- build-once, kinematic arm (``station: {arm: kinematic}``);
- dask LocalCluster with 1 and with 2 worker processes (kinematic arm), each worker warmed up
  (its cell built) before the timing starts.

The figures depend on the machine and on what else runs on it; the ratios are the result.

    python benchmarks/bench_verify.py [--trials 8] [--duration 10]
"""

import argparse
import dataclasses
import os
import platform
import shutil
import tempfile
import time

from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.verification import engine
from barrierless.verification.engine import RunSpec, run_verification, trial_scenario
from barrierless.verification.judgement import judge_trial


def _scenario(arm: str):
    return load_scenario(
        "two_operators", scenario_text=f"{{perception: ground_truth, station: {{arm: {arm}}}}}"
    )


def _engine_rate(spec, trials, *, folder, **kwargs) -> tuple[float, list]:
    start = time.perf_counter()
    results = run_verification(spec, folder, trials=trials, progress=False, **kwargs)
    return trials / (time.perf_counter() - start), results


def _least(results):
    return [r["verdict"]["min_separation_m"] for r in results]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=8, help="trials per configuration")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s per trial")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    n, work = args.trials, tempfile.mkdtemp(prefix="bench_verify_")
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        f"(shared); {n} trials of {args.duration:g} s per configuration, default cell "
        "(two_operators routine), ground-truth perception"
    )
    rates = {}
    try:
        dynamic = RunSpec.from_scenario(
            _scenario("dynamic"), seed=args.seed, duration=args.duration
        )
        kinematic = RunSpec.from_scenario(
            _scenario("kinematic"), seed=args.seed, duration=args.duration
        )

        start = time.perf_counter()
        rebuilt = []
        for i in range(n):
            scenario, _ = trial_scenario(dynamic, i)
            log = simulate(scenario=scenario)
            rebuilt.append(
                judge_trial(log, p_WBase=engine.worker_cell(dynamic.scenario_yaml, slots=1).p_WBase)
            )
        rates["rebuild-each, dynamic"] = n / (time.perf_counter() - start)

        engine.forget_cells()  # the build is part of the build-once figure
        rates["build-once, dynamic"], once = _engine_rate(dynamic, n, folder=f"{work}/dyn")
        agree = max(
            abs(a["min_separation_m"] - b) for a, b in zip(rebuilt, _least(once), strict=True)
        )
        engine.forget_cells()
        rates["build-once, kinematic"], kin = _engine_rate(kinematic, n, folder=f"{work}/kin")
        arm_gap = max(abs(a - b) for a, b in zip(_least(once), _least(kin), strict=True))

        from distributed import Client, LocalCluster

        dask_results = {}
        for workers in (1, 2):
            with (
                LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                ) as cluster,
                Client(cluster) as client,
            ):
                warm = dataclasses.replace(kinematic, scenario_name="warm-up")
                run_verification(
                    warm, f"{work}/warm{workers}", trials=2 * workers, client=client, progress=False
                )
                rate, results = _engine_rate(
                    kinematic, n, folder=f"{work}/dask{workers}", client=client
                )
                rates[f"dask LocalCluster, {workers} worker(s), kinematic"] = rate
                dask_results[workers] = _least(results)
        same = dask_results[1] == dask_results[2] == _least(kin)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    for name, rate in rates.items():
        print(f"  {name:45s} {rate:6.2f} trials/s  ({1 / rate:.2f} s a trial)")
    base = rates["rebuild-each, dynamic"]
    print(
        f"  ratio build-once / rebuild-each (dynamic):   {rates['build-once, dynamic'] / base:.2f}"
    )
    print(
        "  ratio kinematic / dynamic (build-once):      "
        f"{rates['build-once, kinematic'] / rates['build-once, dynamic']:.2f}"
    )
    two = rates["dask LocalCluster, 2 worker(s), kinematic"]
    one = rates["dask LocalCluster, 1 worker(s), kinematic"]
    print(f"  ratio dask 2 workers / 1 worker:             {two / one:.2f} (target >= 1.8)")
    print(f"  rebuild-each and build-once agree on the least separation to {agree:.1e} m")
    print(f"  kinematic vs dynamic arm: least separation differs by up to {arm_gap:.3f} m")
    print(f"  dask 1 worker, dask 2 workers and the in-process engine give the same trials: {same}")


if __name__ == "__main__":
    main()
