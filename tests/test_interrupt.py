"""Ctrl-C inside a trial's simulation: no caller takes a cut-short trial for a finished one."""

import numpy as np
import pytest

from barrierless.diagrams.simulate import TrialRunner, build_cell
from barrierless.scenario_loading import load_scenario
from barrierless.verification import engine
from barrierless.verification.engine import RESULTS_FILE, RunSpec, read_results, run_verification

FAST = (
    "{perception: ground_truth, station: {arm: kinematic}, "
    "verification: {operators_max: 2, dwell_range: [0.2, 0.5]}}"
)


class InterruptingSimulator:
    """A Simulator that raises KeyboardInterrupt (Ctrl-C) once asked to go past ``after_s``,
    ``times`` times at most (then it simulates as the real one)."""

    def __init__(self, simulator, after_s: float, times: int = 1):
        self._simulator, self._after, self.left = simulator, after_s, times

    def __getattr__(self, name):
        return getattr(self._simulator, name)

    def AdvanceTo(self, t):
        if t > self._after and self.left > 0:
            self.left -= 1
            # Part of the step is done, as where a real Ctrl-C lands mid-step.
            self._simulator.AdvanceTo(self._after + 0.004)
            raise KeyboardInterrupt
        return self._simulator.AdvanceTo(t)


@pytest.fixture(scope="module")
def runner():
    return TrialRunner(build_cell(load_scenario("worst_case_approach", scenario_text=FAST)))


def test_an_interrupted_trial_raises_unless_its_part_is_asked_for(runner):
    real = runner.simulator
    try:
        runner.simulator = InterruptingSimulator(real, after_s=0.6)
        with pytest.raises(KeyboardInterrupt):
            runner.run(duration=1.5)
        runner.simulator = InterruptingSimulator(real, after_s=0.6)
        log = runner.run(duration=1.5, partial_on_interrupt=True)
    finally:
        runner.simulator = real
    assert log.interrupted and 0.6 < log.simulated_s < 1.0
    # Every logged series has the same samples, up to where the run stopped.
    T = len(log.times)
    assert T > 0 and log.times[-1] <= log.simulated_s + 1e-9
    for series in (log.operator_states, log.zones, log.speed_scale, log.arm_q, log.path_speed):
        assert series is not None and len(series) == T
    whole = runner.run(duration=1.5)
    assert not whole.interrupted
    np.testing.assert_array_equal(whole.arm_q[:T], log.arm_q)


def test_verify_keeps_only_finished_trials_when_a_trial_is_interrupted(tmp_path):
    """One worker, in process: Ctrl-C inside trial 2 stops the run; trials 0 and 1 are kept,
    trial 2 is not recorded, and --resume then gives the uninterrupted run."""
    spec = RunSpec.from_scenario(
        load_scenario("worst_case_approach", scenario_text=FAST), seed=5, duration=1.5, name="t"
    )
    whole = run_verification(spec, tmp_path / "whole", trials=4, progress=False)
    started = []

    def interrupt_the_third(result):
        started.append(result["index"])
        if len(started) == 2:  # the next trial's simulation is interrupted
            for worker in engine._LOCAL.cells.values():
                worker.runner.simulator = InterruptingSimulator(
                    worker.runner.simulator, after_s=0.5
                )

    try:
        with pytest.raises(KeyboardInterrupt):
            run_verification(
                spec, tmp_path / "cut", trials=4, progress=False, on_result=interrupt_the_third
            )
    finally:
        engine.forget_cells()
    assert sorted(read_results(tmp_path / "cut" / RESULTS_FILE)) == [0, 1]
    resumed = run_verification(spec, tmp_path / "cut", trials=4, progress=False, resume=True)

    def without_timing(results):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in results]

    assert without_timing(resumed) == without_timing(whole)


def test_an_interrupted_recording_is_not_kept(tmp_path, monkeypatch):
    """evaluate zones: Ctrl-C while a recording simulates leaves no cache file behind (a kept
    part was read back as the whole recording)."""
    from barrierless.diagrams import simulate as simulate_module
    from barrierless.verification import perception_eval

    real = simulate_module.Simulator
    monkeypatch.setattr(
        simulate_module,
        "Simulator",
        lambda diagram: InterruptingSimulator(real(diagram), after_s=0.2),
    )
    scenario = load_scenario(
        "one_camera",
        scenario_text="{duration: 0.6, perception_config: {detector: {kind: geometric}}}",
    )
    cache = tmp_path / "recordings" / "seed_1.json"
    with pytest.raises(KeyboardInterrupt):
        perception_eval.recording_cached(scenario, cache)
    assert not cache.exists() and not list(tmp_path.rglob("*.json"))
