"""Instructions a verification trial costs, counted by valgrind's callgrind (load-independent).

Wall-clock time on a shared machine moves with whatever else runs; the number of instructions
a trial executes does not. This runs the engine's trials (``run_trial``: draw, simulate, judge)
under ``valgrind --tool=callgrind`` with the instrumentation off while Python starts and the
cells for every operator count are built, switched on (a callgrind client request, from a
helper compiled with ``cc`` against valgrind's ``callgrind.h``) for the trials only. The
count over the trial count is the instructions of one trial.

    python benchmarks/trial_instructions.py [--trials 4] [--duration 2] [--seed 0]
        [--scenario two_operators] [--scenario-text "{perception: surrogate, station: {arm:
        kinematic}}"] [--keep FILE]

(``--keep`` keeps callgrind's profile for ``callgrind_annotate``.) To convert to seconds, time
the same trials natively on an idle core (``bench_verify.py`` gives the trials per second).
The counted process runs with ``PYTHONHASHSEED=0`` and one BLAS thread, so counts compare
across runs (with a random hash seed the default cell's count moved by up to 3 %).
"""

import argparse
import ctypes
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

# The one-camera cell, as the README's figures were measured (the default cell has five).
DEFAULT_TEXT = "{perception: surrogate, cameras: [], station: {arm: kinematic}}"
_HELPER_C = """
#include <valgrind/callgrind.h>
void instrumentation_on(void) { CALLGRIND_START_INSTRUMENTATION; }
void instrumentation_off(void) { CALLGRIND_STOP_INSTRUMENTATION; }
"""


def _helper(folder: str) -> ctypes.CDLL:
    """The client requests as a shared library (they do nothing outside valgrind)."""
    source, library = pathlib.Path(folder) / "helper.c", pathlib.Path(folder) / "helper.so"
    source.write_text(_HELPER_C)
    subprocess.run(["cc", "-shared", "-fPIC", "-O1", "-o", library, source], check=True)
    return ctypes.CDLL(str(library))


def _run_inside(
    trials: int, duration: float, seed: int, scenario: str, text: str, folder: str
) -> None:
    """The measured process: builds the cells, then runs trials 0 .. trials-1."""
    from barrierless.scenario_loading import load_scenario
    from barrierless.verification import engine

    spec = engine.RunSpec.from_scenario(
        load_scenario(scenario, scenario_text=text), seed=seed, duration=duration
    )
    for slots in range(1, spec.scenario().verification.operators_max + 1):
        engine.worker_cell(spec.scenario_yaml, slots=slots)
    helper = _helper(folder)
    results = []
    helper.instrumentation_on()
    for index in range(trials):
        results.append(engine.run_trial(spec, index))
    helper.instrumentation_off()
    for result in results:
        verdict = result["verdict"]
        print(
            f"trial {result['index']}: {len(result['walkers'])} operator(s), least separation "
            f"{verdict['min_separation_m']:.6f} m, violations {verdict['violations']}"
        )


def _count(
    trials: int, duration: float, seed: int, scenario: str, text: str, keep: str | None
) -> int:
    with tempfile.TemporaryDirectory(prefix="trial_instructions_") as folder:
        command = [
            "valgrind",
            "--tool=callgrind",
            "--instr-atstart=no",
            f"--callgrind-out-file={folder}/callgrind.out",
            sys.executable,
            __file__,
            "--inside",
            f"--folder={folder}",
            f"--trials={trials}",
            f"--duration={duration}",
            f"--seed={seed}",
            f"--scenario={scenario}",
            f"--scenario-text={text}",
        ]
        # A fixed string-hash seed and one BLAS thread: dict and set layouts (hence some code
        # paths' instructions) follow PYTHONHASHSEED, which moved the default cell's count by
        # up to 3 % from run to run; with it fixed the count repeats to 0.1 %.
        environment = dict(os.environ, PYTHONHASHSEED="0")
        environment |= {
            k: "1" for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
        }
        done = subprocess.run(command, capture_output=True, text=True, env=environment)
        if done.returncode != 0:
            # The counted process's own error (a scenario refused, say), not valgrind's noise.
            lines = [line for line in done.stderr.splitlines() if not line.startswith("==")]
            sys.exit(
                f"the counted trials failed (exit status {done.returncode}):\n"
                + "\n".join(lines[-25:])
            )
        if keep:
            shutil.copy(f"{folder}/callgrind.out", keep)
    sys.stdout.write(done.stdout)
    found = re.findall(r"Collected : (\d+)", done.stderr)
    if not found:
        raise RuntimeError(f"no instruction count in valgrind's output:\n{done.stderr[-2000:]}")
    return int(found[-1])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--duration", type=float, default=2.0, help="simulated s per trial")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--scenario", default="two_operators", help="shipped scenario name or YAML file"
    )
    parser.add_argument("--scenario-text", default=DEFAULT_TEXT)
    parser.add_argument("--keep", help="keep callgrind's profile in this file")
    parser.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--folder", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inside:
        _run_inside(
            args.trials, args.duration, args.seed, args.scenario, args.scenario_text, args.folder
        )
        return
    if args.trials < 1:
        parser.error(f"--trials={args.trials} must be >= 1")
    total = _count(
        args.trials, args.duration, args.seed, args.scenario, args.scenario_text, args.keep
    )
    per_trial = total / args.trials
    print(
        f"{args.trials} trials of {args.duration:g} s (seed {args.seed}, {args.scenario}, "
        f"{args.scenario_text}): "
        f"{total / 1e6:.0f} M instructions; {per_trial / 1e6:.1f} M a trial "
        f"({per_trial / args.duration / 1e6:.1f} M a simulated s)"
    )


if __name__ == "__main__":
    main()
