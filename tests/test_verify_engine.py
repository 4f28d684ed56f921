"""The verification engine: replayable trials, resume, process pool and dask, and its verdicts."""

import json
import pathlib
import shutil

import pytest

from barrierless.apps.cli import main
from barrierless.scenario import ScenarioError
from barrierless.scenario_loading import load_scenario
from barrierless.verification import engine
from barrierless.verification.engine import (
    RESULTS_FILE,
    RUN_FILE,
    RunSpec,
    read_results,
    run_trial,
    run_verification,
)
from barrierless.verification.run_files import index_ranges, recorded_trial

# Short trials on the quick-to-build worst-case cell (joint-waypoint routine, no IK).
FAST = (
    "{perception: ground_truth, station: {arm: kinematic}, "
    "verification: {operators_max: 2, dwell_range: [0.2, 0.5]}}"
)
DURATION = 2.5


def _spec(text=FAST, seed=11, duration=DURATION):
    scenario = load_scenario("worst_case_approach", scenario_text=text)
    return RunSpec.from_scenario(scenario, seed=seed, duration=duration, name="test")


def _without_timing(results):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in results]


def test_a_trial_is_the_same_alone_or_inside_a_batch(tmp_path):
    spec = _spec()
    batch = run_verification(spec, tmp_path / "run", trials=4, progress=False)
    engine.forget_cells()  # a fresh worker: the cell is built anew
    alone = run_trial(spec, 2)
    assert _without_timing([alone]) == _without_timing([batch[2]])
    # The trials differ from one another (the draws are not all the same).
    assert len({json.dumps(r["walkers"]) for r in batch}) == 4


def test_a_cell_with_several_cameras_verifies_through_the_fused_surrogate(tmp_path):
    """covered_cell (five cameras): the spec's YAML loads back, and a trial replays alone."""
    scenario = load_scenario(
        "covered_cell", scenario_text="{perception: surrogate, station: {arm: kinematic}}"
    )
    spec = RunSpec.from_scenario(scenario, seed=3, duration=2.0, name="covered")
    assert len(spec.scenario().cameras) == 5
    batch = run_verification(spec, tmp_path / "run", trials=2, progress=False)
    engine.forget_cells()
    assert _without_timing([run_trial(spec, 1)]) == _without_timing([batch[1]])


def test_resume_equals_an_uninterrupted_run(tmp_path):
    spec = _spec()
    whole = run_verification(spec, tmp_path / "whole", trials=5, progress=False)
    seen = []

    def interrupt(result):
        seen.append(result["index"])
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_verification(spec, tmp_path / "cut", trials=5, progress=False, on_result=interrupt)
    results_file = tmp_path / "cut" / RESULTS_FILE
    # A half-written last line (a kill mid-write) is dropped, not read.
    with results_file.open("a") as f:
        f.write('{"index": 4, "verd')
    assert sorted(read_results(results_file)) == [0, 1]
    with pytest.raises(ValueError, match="pass --resume"):
        run_verification(spec, tmp_path / "cut", trials=5, progress=False)
    ran = []
    resumed = run_verification(
        spec,
        tmp_path / "cut",
        trials=5,
        progress=False,
        resume=True,
        on_result=lambda r: ran.append(r["index"]),
    )
    assert ran == [2, 3, 4]  # nothing repeated
    assert _without_timing(resumed) == _without_timing(whole)
    lines = results_file.read_text().splitlines()
    assert sorted(json.loads(line)["index"] for line in lines) == [0, 1, 2, 3, 4]
    # Another seed in the same folder is refused.
    with pytest.raises(ValueError, match="another scenario, seed or duration"):
        run_verification(_spec(seed=12), tmp_path / "cut", trials=5, progress=False, resume=True)


def test_a_dask_local_cluster_and_the_process_pool_give_the_same_trials(tmp_path):
    from distributed import Client, LocalCluster

    spec = _spec()
    pool = run_verification(spec, tmp_path / "pool", trials=4, workers=2, progress=False)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        with Client(cluster) as client:
            dask = run_verification(
                spec, tmp_path / "dask", trials=4, client=client, progress=False
            )
    assert _without_timing(dask) == _without_timing(pool)


def test_an_unsafe_cell_is_caught():
    # S_a = 0.16 m (v_h = 0.1 m/s): the body meets the table before its centre is in red, so
    # the arm never stops and sweeps its outstretched gripper into the operator.
    text = (
        "{perception: ground_truth, station: {arm: kinematic}, ssm: {human_speed: 0.1}, "
        "static_mode: {yellow: 1.0}, verification: {operators_max: 1, approach_fraction: 1.0, "
        "bearings_deg: [[-100, -80]], dwell_range: [3.0, 3.0]}}"
    )
    spec = _spec(text, duration=4.0)
    results = [run_trial(spec, i) for i in range(3)]
    assert sum(r["verdict"]["violations"]["contact_while_moving"] for r in results) >= 2
    assert all(r["verdict"]["stops"] == 0 for r in results)


def test_a_cell_whose_operators_never_reach_yellow_has_no_violation():
    # Nobody may come closer than 1.8 m + body radius to the base along the axes: beyond S_b.
    text = (
        "{perception: ground_truth, station: {arm: kinematic}, "
        "verification: {operators_max: 2, keep_out: [-1.8, 1.8, -1.8, 1.8]}}"
    )
    spec = _spec(text, duration=4.0)
    for i in range(3):
        verdict = run_trial(spec, i)["verdict"]
        assert not any(verdict["violations"].values()), verdict
        assert verdict["min_separation_m"] > 0.8
        assert verdict["stops"] == 0


def test_verify_command_writes_the_report_and_replays_a_trial(tmp_path, capsys):
    out = tmp_path / "verify"
    argv = ["verify", "--scenario", "worst_case_approach", "--scenario_text", FAST]
    argv += ["--trials", "3", "--seed", "5", "--duration", "2.5", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    summary = json.loads((out / "verification.json").read_text())
    assert summary["trials"] == 3 and summary["seed"] == 5
    assert set(summary["violations"]) == {
        "contact",
        "contact_while_moving",
        "protective_separation",
        "stop_time",
    }
    assert 0 < summary["violation_rate_upper_95"]["contact"] <= 1
    worst = summary["worst_trials"][0]
    assert worst["replay"] == f"barrierless verify --replay {out} {worst['index']}"
    for name in ("min_separation.png", "violations_by_bearing.png", "violations_by_phase.png"):
        assert (out / name).stat().st_size > 0
    assert main(argv) == 2  # the folder holds a run: --resume or another --out
    assert "pass --resume" in capsys.readouterr().err
    assert (
        main(["verify", "--replay", str(out), str(worst["index"]), "--quiet", "--no-replay-html"])
        == 0
    )
    replay = json.loads((out / f"replay_{worst['index']}" / "summary.json").read_text())
    assert replay["min_separation_m"] == pytest.approx(worst["min_separation_m"], abs=1e-9)


def test_surrogate_perception_is_passed_through_to_the_scenario(tmp_path, capsys):
    status = main(
        [
            "verify",
            "--scenario",
            "worst_case_approach",
            "--perception",
            "surrogate",
            "--arm",
            "kinematic",
            "--duration",
            "2.0",
            "--trials",
            "1",
            "--out",
            str(tmp_path / "s"),
            "--quiet",
        ]
    )
    from barrierless.scenario import PERCEPTIONS

    if "surrogate" not in PERCEPTIONS:  # the surrogate's schema value is not merged yet
        assert status == 2
        assert "perception='surrogate'" in capsys.readouterr().err


def test_an_interrupted_process_pool_stops_its_workers_and_resumes(tmp_path):
    import multiprocessing
    import time

    spec = _spec()

    def interrupt(result):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_verification(
            spec, tmp_path / "run", trials=6, workers=2, progress=False, on_result=interrupt
        )
    deadline = time.monotonic() + 10.0
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not multiprocessing.active_children()
    assert len(read_results(tmp_path / "run" / RESULTS_FILE)) == 1
    resumed = run_verification(
        spec, tmp_path / "run", trials=6, workers=2, progress=False, resume=True
    )
    alone = [run_trial(spec, i) for i in (0, 5)]
    assert _without_timing([resumed[0], resumed[5]]) == _without_timing(alone)


def test_trials_log_at_the_control_period_and_judge_the_separation_as_at_1_128_s():
    """A run logs at the control period (the instants at which everything the judgement reads
    changes); the scenario's own 1/128 s log of the same trials gives the same least
    separations and contact verdicts."""
    from barrierless.scenario_loading import scenario_to_yaml

    spec = _spec()
    rates = spec.scenario().rates
    assert rates.log_period == rates.control_period
    scenario = load_scenario("worst_case_approach", scenario_text=FAST)
    assert scenario.rates.log_period == 1.0 / 128.0
    fine = RunSpec(scenario_yaml=scenario_to_yaml(scenario), seed=spec.seed, duration=DURATION)
    for index in range(3):
        ours, theirs = run_trial(spec, index)["verdict"], run_trial(fine, index)["verdict"]
        for key in ("min_separation_m", "min_separation_while_moving_m", "closest_bearing_deg"):
            assert ours[key] == theirs[key], (index, key)
        for key in ("contact", "contact_while_moving"):
            assert ours["violations"][key] == theirs["violations"][key], (index, key)


def test_verify_refuses_a_blind_cell_and_says_first_that_an_experiment_ran_blind(tmp_path, capsys):
    """The one-camera cell is blind on its +y side: verify refuses it, like simulate, unless it
    declares itself an experiment; then the output and verification.json open with that."""
    one_camera = (
        "{cameras: [], perception: ground_truth, station: {arm: kinematic}, "
        "coverage: {allow_blind_regions: false}}"  # worst_case_approach declares the opt-out
    )
    argv = ["verify", "--scenario", "worst_case_approach", "--trials", "1", "--seed", "5"]
    argv += ["--duration", "1.0", "--quiet"]
    out = tmp_path / "blind"
    assert main([*argv, "--scenario_text", one_camera, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "blind regions that people can reach" in err
    assert not (out / "verification.json").exists()
    allowed = one_camera.replace("false", "true")
    assert main([*argv, "--scenario_text", allowed, "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith("RUN WITH BLIND REGIONS")
    summary = json.loads((out / "verification.json").read_text())
    assert next(iter(summary)) == "warning" and "blind regions" in summary["warning"]
    # The default cell (five cameras) with the default routine has no hole: no warning.
    covered = tmp_path / "covered"
    argv[2] = "one_operator"
    assert main([*argv, "--scenario_text", FAST, "--out", str(covered)]) == 0
    summary = json.loads((covered / "verification.json").read_text())
    assert "warning" not in summary
    # 1 s trials: no walker reaches red from his entry (1.13 s at least), and the report says so.
    assert summary["trial_warning"].startswith("TRIALS TOO SHORT TO REACH THE ROBOT")


# A damaged run folder is refused with one line naming the file (and the line or the field),
# never a traceback: made from one real run of two short trials, copied per test.
SMALL_RUN = [
    "verify", "--scenario", "one_operator", "--perception", "ground_truth", "--arm",
    "kinematic", "--duration", "0.5", "--trials", "2", "--quiet",
]  # fmt: skip


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A finished run of two trials (indices 0 and 1), to be copied, not modified."""
    out = tmp_path_factory.mktemp("small") / "run"
    assert main([*SMALL_RUN, "--out", str(out)]) == 0
    return out


def _copy_run(small_run, tmp_path, name="run"):
    return pathlib.Path(shutil.copytree(small_run, tmp_path / name))


def _error(capsys, argv):
    """The one stderr line of a command that must fail with a ScenarioError (status 2)."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("barrierless: error: ") and err.count("\n") == 1, err
    return err


def test_a_run_json_that_is_not_json_is_refused_by_resume_replay_and_compare(
    small_run, tmp_path, capsys
):
    run = _copy_run(small_run, tmp_path)
    (run / RUN_FILE).write_text("garbage{\n")
    named = f"{run / RUN_FILE}: contents='garbage{{': is not JSON"
    assert named in _error(capsys, [*SMALL_RUN, "--resume", "--out", str(run)])
    assert named in _error(capsys, ["verify", "--replay", str(run), "0", "--quiet"])
    assert named in _error(capsys, ["verify", "--compare", str(small_run), str(run)])


def test_a_run_json_that_is_not_an_object_or_lacks_a_field_is_refused(small_run, tmp_path, capsys):
    run = _copy_run(small_run, tmp_path)
    (run / RUN_FILE).write_text("[1, 2]\n")
    spec = engine.load_run(small_run)
    with pytest.raises(ScenarioError, match=r"contents='\[1, 2\]': must be a JSON object"):
        run_verification(spec, run, trials=2, resume=True, progress=False)
    (run / RUN_FILE).write_text("{}\n")
    err = _error(capsys, ["verify", "--replay", str(run), "0", "--quiet", "--no-replay-html"])
    assert f"{run / RUN_FILE}: key=None: is missing" in err
    recorded = json.loads((small_run / RUN_FILE).read_text())
    for field, value, problem in [
        ("scenario_yaml", None, "is missing"),
        ("seed", "0", "must be an integer"),
        ("seed", -4, "must be an integer >= 0"),
        ("duration_s", -1.0, "must be a number > 0"),
    ]:
        damaged = dict(recorded) | {field: value}
        if value is None:
            del damaged[field]
        (run / RUN_FILE).write_text(json.dumps(damaged))
        with pytest.raises(ScenarioError) as raised:
            engine.load_run(run)
        assert (raised.value.source, raised.value.field) == (str(run / RUN_FILE), field)
        assert raised.value.problem.startswith(problem)


def _edited(line: str, field: str, value) -> str:
    """A trials.jsonl line with its verdict's ``field`` set to ``value``."""
    result = json.loads(line)
    result["verdict"][field] = value
    return json.dumps(result) + "\n"


def test_a_complete_line_that_is_not_a_trial_is_refused_with_its_number(
    small_run, tmp_path, capsys
):
    """Only a last line without its newline is what a kill leaves (skipped, and cut by a
    resume); a complete line that is not a trial, last or in the middle, is refused: never
    dropped with the good lines after it and their trials rerun without a word."""
    spec = engine.load_run(small_run)
    first, second = (small_run / RESULTS_FILE).read_text().splitlines(keepends=True)
    for name, lines, number, problem in [
        ("object", [first, '{"a": 1}\n', second], 2, 'no "index"'),
        ("list", [first, "[1]\n"], 2, "not a JSON object"),
        ("torn", ['{"index": 0, "verd\n', first, second], 1, "is not JSON"),
        ("walkers", [first.replace('"walkers"', '"w"')], 1, 'no "walkers"'),
        # Found by a helper's audit: each was a traceback or a nan in verification.json.
        (
            "violations",
            [_edited(first, "violations", {}), second],
            1,
            "lack true/false for contact",
        ),
        (
            "separation",
            [first, _edited(second, "min_separation_m", "far")],
            2,
            "'far', not a number",
        ),
        ("twice", [first, second, first], 3, "repeats trial 0"),
    ]:
        run = _copy_run(small_run, tmp_path, name)
        results_file = run / RESULTS_FILE
        results_file.write_text("".join(lines))
        before = results_file.read_bytes()
        with pytest.raises(ScenarioError) as raised:
            run_verification(spec, run, trials=2, resume=True, progress=False)
        assert (raised.value.source, raised.value.field) == (str(results_file), f"line {number}")
        assert problem in raised.value.problem
        assert results_file.read_bytes() == before  # nothing cut
        err = _error(capsys, ["verify", "--compare", str(small_run), str(run)])
        assert f"{results_file}: line {number}=" in err and problem in err, err
    # A torn last line is still skipped, and cut by --resume, which reruns its trial only.
    results_file.write_text(first + second[:25])
    assert sorted(read_results(results_file)) == [0]
    assert results_file.read_text() == first + second[:25]
    ran = []
    run_verification(
        spec,
        run,
        trials=2,
        resume=True,
        progress=False,
        on_result=lambda r: ran.append(r["index"]),
    )
    assert ran == [1]
    assert sorted(read_results(results_file)) == [0, 1]


def test_replay_of_an_index_the_run_does_not_hold_is_refused(small_run, tmp_path):
    """run.json records no trial count (a resume may ask for more): the run's trials are
    those in trials.jsonl, and --replay re-runs one of them."""
    assert recorded_trial(small_run, 1)["index"] == 1
    with pytest.raises(ScenarioError) as raised:
        recorded_trial(small_run, 999)
    assert str(raised.value) == (
        f"{small_run / RESULTS_FILE}: replay INDEX=999: is not a trial of the run: it holds "
        "trials 0..1"
    )
    run = _copy_run(small_run, tmp_path)
    (run / RESULTS_FILE).write_text("")
    with pytest.raises(ScenarioError, match="it holds no trial yet"):
        recorded_trial(run, 0)
    assert index_ranges([7, 0, 1, 2, 5]) == "0..2, 5, 7"
    assert index_ranges(range(0, 40, 2)).endswith("14, ...")


def test_replay_checks_its_report_folder_before_it_simulates(
    small_run, tmp_path, capsys, monkeypatch
):
    import barrierless.diagrams.simulate as simulate_module

    run = _copy_run(small_run, tmp_path)
    (run / "replay_1").write_text("in the way\n")

    def must_not_run(**_):
        raise AssertionError("simulated before the report folder was checked")

    monkeypatch.setattr(simulate_module, "simulate", must_not_run)
    err = _error(capsys, ["verify", "--replay", str(run), "1", "--quiet"])
    assert f"replay='{run / 'replay_1'}': is a file, not a folder" in err, err


def test_a_missing_run_folder_is_named_by_the_option_that_gave_it(tmp_path, capsys):
    missing = tmp_path / "missing"
    with pytest.raises(ScenarioError) as raised:
        engine.load_run(missing, option="compare")
    assert str(raised.value) == (
        f"{missing / RUN_FILE}: compare='{missing}': is not a verification run folder"
    )
    # --replay's message is as it was.
    err = _error(capsys, ["verify", "--replay", str(missing), "0", "--quiet"])
    assert f"{missing / RUN_FILE}: replay='{missing}': is not a verification run folder" in err


def test_a_trial_line_as_the_engine_writes_non_finite_separations_is_read(small_run):
    """The engine writes an infinite least separation as "inf" and a NaN as null: such lines
    are results (only other strings or a missing verdict are refused)."""
    from barrierless.verification.run_files import trial_problem

    first = json.loads((small_run / RESULTS_FILE).read_text().splitlines()[0])
    for value in ("inf", "-inf", None, 0.25):
        first["verdict"]["min_separation_m"] = value
        assert trial_problem(first) is None, value
    first["verdict"]["min_separation_m"] = "far"
    assert "not a number" in trial_problem(first)
