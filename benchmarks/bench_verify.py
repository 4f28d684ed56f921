"""Trials per second of `barrierless verify`'s engine, against a rebuild-per-trial baseline.

All in one run, on the same sampled trials (two_operators' pick-and-place routine, 10 s trials
drawn by the sampler from seed 0; the one-camera cell, on which the README's first figures were
measured, or with ``--five-cameras`` the default cell as shipped: its five ceiling cameras, the
fused surrogate and the world tracker):

- rebuild-each, dynamic arm, ground-truth perception: ``simulate()`` builds the cell (plant,
  inverse kinematics, toppra) for every trial, then the trial is judged;
- build-once, ground-truth perception, dynamic and kinematic arm (``station: {arm:
  kinematic}``): the engine in one process (one build, then a Context reset a trial), the
  builds included in the time;
- surrogate perception (``perception: surrogate``), kinematic arm, issue 9's throughput
  configuration: rebuild-each (``simulate()`` per trial) and build-once with the cells built
  beforehand (one per operator count, as a long run amortizes them: the steady rate);
- dask LocalCluster with 1 and with 2 worker processes on the surrogate configuration, each
  worker's cells built (every operator count) before the timing starts.

The machine (CPU model, cores) and the load average before and after are printed: the figures
depend on what else runs; the ratios are the result. Targets (issue 9): >= 10 trials/s on the
2-core machine with surrogate perception, dask 2 workers >= 1.8x one.

    python benchmarks/bench_verify.py [--trials 8] [--surrogate-trials 24] [--duration 10]
        [--five-cameras]
"""

import argparse
import os
import shutil
import tempfile
import time

from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.verification import engine
from barrierless.verification.engine import RunSpec, run_verification, trial_scenario
from barrierless.verification.judgement import judge_trial


def _scenario(arm: str, perception: str = "ground_truth", *, five_cameras: bool = False):
    # The one-camera cell (its one-camera surrogate), as the README's first figures were
    # measured; or the default cell's five cameras (the fused surrogate, the world tracker).
    cameras = "" if five_cameras else "cameras: [], "
    return load_scenario(
        "two_operators",
        scenario_text=f"{{perception: {perception}, {cameras}station: {{arm: {arm}}}}}",
    )


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def _load() -> str:
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def _engine_rate(spec, trials, *, folder, **kwargs) -> tuple[float, list]:
    start = time.perf_counter()
    results = run_verification(spec, folder, trials=trials, progress=False, **kwargs)
    return trials / (time.perf_counter() - start), results


def _rebuild_rate(spec, trials) -> tuple[float, list]:
    """simulate() per trial (a fresh cell each), judged as the engine judges."""
    p_WBase = engine.worker_cell(spec.scenario_yaml, slots=1).p_WBase
    start = time.perf_counter()
    verdicts = []
    for i in range(trials):
        scenario, _ = trial_scenario(spec, i)
        verdicts.append(judge_trial(simulate(scenario=scenario), p_WBase=p_WBase))
    return trials / (time.perf_counter() - start), [v["min_separation_m"] for v in verdicts]


def _least(results):
    return [r["verdict"]["min_separation_m"] for r in sorted(results, key=lambda r: r["index"])]


def _warm_cells(scenario_yaml: str, most: int) -> int:
    """Builds this thread's cells for 1 .. most operators (run on a worker)."""
    for slots in range(1, most + 1):
        engine.worker_cell(scenario_yaml, slots=slots)
    return most


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=8, help="trials per configuration")
    parser.add_argument(
        "--surrogate-trials",
        type=int,
        default=24,
        help="trials of the build-once and dask surrogate configurations",
    )
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s per trial")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--five-cameras",
        action="store_true",
        help="the default cell's five cameras (fused surrogate, world tracker) instead of one",
    )
    args = parser.parse_args()
    cell = "the default cell (five cameras)" if args.five_cameras else "the one-camera cell"
    n, ns, work = args.trials, args.surrogate_trials, tempfile.mkdtemp(prefix="bench_verify_")
    print(
        f"machine: {_cpu_model()}, {os.cpu_count()} cores (shared); load average "
        f"{_load()} at the start; {args.duration:g} s trials of {cell} "
        f"(two_operators routine), {n} a configuration ({ns} for build-once and dask surrogate)"
    )
    rates = {}
    try:
        dynamic, kinematic, surrogate = (
            RunSpec.from_scenario(scenario, seed=args.seed, duration=args.duration)
            for scenario in (
                _scenario("dynamic", five_cameras=args.five_cameras),
                _scenario("kinematic", five_cameras=args.five_cameras),
                _scenario("kinematic", "surrogate", five_cameras=args.five_cameras),
            )
        )
        rates["rebuild-each, dynamic, ground truth"], rebuilt = _rebuild_rate(dynamic, n)

        engine.forget_cells()  # the build is part of the build-once figure
        rates["build-once, dynamic, ground truth"], once = _engine_rate(
            dynamic, n, folder=f"{work}/dyn"
        )
        agree = max(abs(a - b) for a, b in zip(rebuilt, _least(once), strict=True))
        engine.forget_cells()
        rates["build-once, kinematic, ground truth"], kin = _engine_rate(
            kinematic, n, folder=f"{work}/kin"
        )
        arm_gap = max(abs(a - b) for a, b in zip(_least(once), _least(kin), strict=True))

        rates["rebuild-each, kinematic, surrogate"], rebuilt_surrogate = _rebuild_rate(surrogate, n)
        most = surrogate.scenario().verification.operators_max
        _warm_cells(surrogate.scenario_yaml, most)
        rates["build-once, kinematic, surrogate (cells built)"], steady = _engine_rate(
            surrogate, ns, folder=f"{work}/sur"
        )
        surrogate_agree = max(
            abs(a - b) for a, b in zip(rebuilt_surrogate, _least(steady)[:n], strict=True)
        )

        from distributed import Client, LocalCluster

        dask_results = {}
        for workers in (1, 2):
            with (
                LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                ) as cluster,
                Client(cluster) as client,
            ):
                client.wait_for_workers(workers)
                warm = [
                    client.submit(
                        _warm_cells, surrogate.scenario_yaml, most, workers=[address], pure=False
                    )
                    for address in client.scheduler_info()["workers"]
                ]
                client.gather(warm)
                rate, results = _engine_rate(
                    surrogate, ns, folder=f"{work}/dask{workers}", client=client
                )
                rates[f"dask LocalCluster, {workers} worker(s), surrogate"] = rate
                dask_results[workers] = _least(results)
        same = dask_results[1] == dask_results[2] == _least(steady)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    for name, rate in rates.items():
        print(f"  {name:50s} {rate:6.2f} trials/s  ({1 / rate:.3f} s a trial)")
    base = rates["rebuild-each, dynamic, ground truth"]
    once, kin = (
        rates["build-once, dynamic, ground truth"],
        rates["build-once, kinematic, ground truth"],
    )
    steady_rate = rates["build-once, kinematic, surrogate (cells built)"]
    one = rates["dask LocalCluster, 1 worker(s), surrogate"]
    two = rates["dask LocalCluster, 2 worker(s), surrogate"]
    print(f"  ratio build-once / rebuild-each (dynamic, ground truth):  {once / base:.2f}")
    print(f"  ratio kinematic / dynamic (build-once, ground truth):     {kin / once:.2f}")
    print(
        "  ratio build-once / rebuild-each (kinematic, surrogate):   "
        f"{steady_rate / rates['rebuild-each, kinematic, surrogate']:.2f}"
    )
    print(
        f"  ratio dask 2 workers / 1 worker (surrogate):              {two / one:.2f} (target >= 1.8)"
    )
    print(f"  dask 2 workers, surrogate: {two:.2f} trials/s (target >= 10)")
    print(f"  rebuild-each and build-once agree on the least separation to {agree:.1e} m")
    print(f"  (surrogate: to {surrogate_agree:.1e} m)")
    print(f"  kinematic vs dynamic arm: least separation differs by up to {arm_gap:.3f} m")
    print(f"  dask 1 worker, dask 2 workers and the in-process engine give the same trials: {same}")
    print(f"  load average at the end: {_load()}")


if __name__ == "__main__":
    main()
