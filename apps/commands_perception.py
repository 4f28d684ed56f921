"""The perception commands: train-detector, perceive, evaluate, fit-surrogate."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

from barrierless.apps.commands_common import (
    check_frames_fit,
    check_seed,
    check_surrogate_file,
    check_threads,
    check_weights_file,
    load_scenario_args,
    note_unused_threads,
    prepare_detector,
    prepare_out_dir,
    prepare_out_file,
    refuse_unused_options,
    scenario_source,
)
from barrierless.scenario import ScenarioError, scenario_ssm

# The most recordings `evaluate zones` draws (each is 30 s to minutes; all are drawn first).
MAX_RECORDINGS = 10_000


def cmd_fit_surrogate(args) -> int:
    from barrierless.apps.fit_surrogate import fit_surrogate_command

    out = prepare_out_file(args.out, "--out")
    try:
        result = fit_surrogate_command(
            folders=args.recordings, out=out, scenario=load_scenario_args(args)
        )
    except ValueError as error:
        print(f"barrierless: error: {error}", file=sys.stderr)
        return 2
    stats = result["statistics"]
    print(
        f"fitted on {result['recordings']} recordings, {result['frames']} frames, "
        f"{result['heads']} frame-head pairs; wrote {args.out}"
    )
    print("detection probability (rows: visible share bins, columns: px from the depth edge):")
    print(f"  visible share edges {list(stats.visibility_edges)}")
    print(f"  border edges px     {list(stats.border_edges_px)}")
    for row in stats.detection_probability:
        print("  " + " ".join(f"{p:.3f}" for p in row))
    bias = stats.horizontal_bias_m
    sigma = [stats.horizontal_covariance_m2[k][k] ** 0.5 for k in range(2)]
    print(
        f"horizontal error: bias ({bias[0] * 1000:.1f}, {bias[1] * 1000:.1f}) mm, "
        f"sigma ({sigma[0] * 1000:.1f}, {sigma[1] * 1000:.1f}) mm"
    )
    return 0


def cmd_train_detector(args) -> int:
    from barrierless.learning.training import load_checkpoint, train_detector  # deferred: torch

    check_threads(args.threads)
    for name, value in (("epochs", args.epochs), ("frames", args.frames)):
        if value < 1:
            raise ScenarioError("command line", name, value, "must be >= 1")
    if args.val_frames < 1:
        raise ScenarioError("command line", "val-frames", args.val_frames, "must be >= 1")
    if args.heldout_frames < 0:
        raise ScenarioError(
            "command line", "heldout-frames", args.heldout_frames, "must be >= 0 (0: no check)"
        )
    check_frames_fit({"--frames": args.frames, "--val-frames": args.val_frames})
    _check_validation_fits(args)
    check_seed(args.seed)
    # Every output path is checked before training (hours on a CPU), not after it.
    out = prepare_out_file(args.out, "--out")
    report = prepare_out_dir(args.report, "--report")
    data_cache = prepare_out_dir(args.data_cache, "--data-cache") if args.data_cache else None
    checkpoint = prepare_out_file(args.checkpoint, "--checkpoint") if args.checkpoint else None
    if checkpoint is not None and checkpoint.is_file():
        # It must load before the training data is made (minutes); that it belongs to this
        # run is checked once the run's key is known.
        load_checkpoint(checkpoint)
    metrics = train_detector(
        seed=args.seed,
        num_train=args.frames,
        num_val=args.val_frames,
        epochs=args.epochs,
        out=out,
        report_dir=report,
        data_cache=data_cache,
        progress=not args.quiet,
        num_threads=args.threads,
        checkpoint=checkpoint,
    )
    print(json.dumps(metrics, indent=2, default=str))
    if args.heldout_frames > 0:
        validate_families_report(args, weights=pathlib.Path(args.out), write_metadata=True)
    return 0


def _check_validation_fits(args) -> None:
    """The validation's two frame sets fit in memory: made one after the other, each with its
    label images."""
    for option, frames in (
        ("--val-frames", args.val_frames),
        ("--heldout-frames", args.heldout_frames),
    ):
        check_frames_fit({option: frames}, labels=True)


def validate_families_report(args, *, weights: pathlib.Path, write_metadata: bool) -> dict:
    """Scores `weights` on both scene families into args.report (families.json,
    families_table.md) and, with write_metadata, into the weights file's metadata."""
    from barrierless.learning.validation import families_table, validate_families

    families = validate_families(
        weights,
        seed=args.seed,
        num_val=args.val_frames,
        num_heldout=args.heldout_frames,
        num_threads=args.threads,
        progress=not args.quiet,
    )
    report = pathlib.Path(args.report)
    report.mkdir(parents=True, exist_ok=True)
    (report / "families.json").write_text(json.dumps(families, indent=2) + "\n")
    (report / "families_table.md").write_text(families_table(families))
    if write_metadata:
        from barrierless.torch_import import torch  # deferred: torch

        data = torch.load(weights, map_location="cpu", weights_only=True)
        data["validation_families"] = json.loads(json.dumps(families))
        torch.save(data, weights)
    print(families_table(families), end="")
    return families


def cmd_validate_detector(args) -> int:
    from barrierless.models import resolve_weights_path

    for name in ("val_frames", "heldout_frames"):
        if getattr(args, name) < 1:
            raise ScenarioError("command line", name, getattr(args, name), "must be >= 1")
    _check_validation_fits(args)
    check_threads(args.threads)
    check_seed(args.seed)
    prepare_out_dir(args.report, "--report")
    try:
        weights = resolve_weights_path(args.weights)
    except ValueError as e:
        raise ScenarioError("command line", "weights", args.weights, str(e)) from None
    check_weights_file(weights, "command line", "weights", args.weights)
    if args.write_metadata:  # the weights file is rewritten after the validation
        prepare_out_file(weights, "--weights")
    validate_families_report(args, weights=weights, write_metadata=args.write_metadata)
    return 0


def _drawn(seeds: list[int], make) -> list:
    """The recordings' scenarios, ``make(seed)`` each; a seed whose walks cannot be drawn is
    refused by name (the sampler's RuntimeError)."""
    scenarios = []
    for seed in seeds:
        try:
            scenarios.append(make(seed))
        except RuntimeError as e:
            raise ScenarioError(
                "command line",
                "seed",
                seed,
                f"its recording cannot be drawn ({e}); start --seed after it, or run the seeds before "
                "and after it as two ranges",
            ) from None
    return scenarios


def cmd_perceive(args) -> int:
    from barrierless.apps.perceive import perceive_folder  # deferred: torch

    scenario = load_scenario_args(args)
    prepare_detector(args, scenario)
    summary = perceive_folder(
        frames_dir=pathlib.Path(args.frames),
        camera_file=pathlib.Path(args.camera),
        out_dir=prepare_out_dir(args.out),
        ssm=scenario_ssm(scenario),
        config=scenario.perception_config,
        base_height=args.base_height,
        progress=not args.quiet,
        joints_file=pathlib.Path(args.joints) if args.joints else None,
        directives_url=scenario.directives_file,
    )
    for skip in summary["skipped"]:
        print(f"skipped frame {skip['frame']} ({skip['file']}): {skip['reason']}", file=sys.stderr)
    if summary["processed"] == 0:
        raise ScenarioError(
            args.frames,
            "frames",
            args.frames,
            f"none of its {summary['frames']} frames could be read",
        )
    per_zone = ", ".join(f"{zone} {n}" for zone, n in summary["rows_per_zone"].items())
    stages = ", ".join(f"{stage} {ms:.1f}" for stage, ms in summary["median_ms"].items())
    print(
        f"{summary['processed']} of {summary['frames']} frames processed, "
        f"{len(summary['skipped'])} skipped; {summary['tracks']} tracks"
    )
    print(f"  track rows per zone: {per_zone}")
    print(f"  median ms per frame: {stages}")
    if summary["robot_filter"] is not None:
        print(f"  detections on the robot dropped: {summary['robot_filter']['dropped_on_robot']}")
    elif not args.joints:
        print("  no robot self-filter (no --joints): a detection on the arm is reported as a head")
    print(f"  wrote {summary['tracks_csv']}")
    return 0


def cmd_evaluate_timing(args) -> int:
    from barrierless.apps.timing import run_timing, timing_table  # deferred: the simulator

    try:
        people = [int(p) for p in args.people.split(",")]
    except ValueError:
        raise ScenarioError("command line", "people", args.people, "must be e.g. 1,2") from None
    for count in people:
        if count not in (1, 2):
            raise ScenarioError("command line", "people", args.people, "each must be 1 or 2")
    if len(set(people)) != len(people):
        raise ScenarioError("command line", "people", args.people, "names a head count twice")
    if not (2 <= args.changes <= _MAX_CHANGES and args.changes % 2 == 0):
        raise ScenarioError(
            "command line", "changes", args.changes, f"must be even and in [2, {_MAX_CHANGES}]"
        )
    base = load_scenario_args(args)
    perception = args.perception or base.perception
    if perception == "rendered":
        prepare_detector(args, base)
    else:
        note_unused_threads(args, f"this run's perception is {perception!r}")
    check_surrogate_file(dataclasses.replace(base, perception=perception), scenario_source(args))
    report = run_timing(
        base,
        people=people,
        changes=args.changes,
        perception=perception,
        out=prepare_out_dir(args.out),
        progress=not args.quiet,
    )
    print(f"perception: {report['perception']}")
    print(timing_table(report), end="")
    print(f"report: {args.out}/timing.json")
    return 0


def _check_evaluation_seeds(args, scenario, seeds: list[int]) -> None:
    """Refuses a recording seed that trained the scenario's CNN detector (one ScenarioError)."""
    from barrierless.systems.head_detector import HeadDetectorModel  # deferred: torch

    weights = scenario.perception_config.detector.weights
    used = {}
    if scenario.perception_config.detector.kind in ("cnn", "cnn_or_geometric"):
        used = HeadDetectorModel.load(weights).metadata.get("training", {}).get("data_seeds", {})
    for seed in seeds:
        if seed in set(used.values()):
            raise ScenarioError(
                "command line", "seed", seed, f"was used to train the detector {weights} ({used})"
            )


# evaluate timing's zone changes (each a walk of seconds) and evaluate zones' frames a recording
# (90,000: 50 minutes of camera at 30 Hz, held in memory with their truth).
_MAX_CHANGES = 10_000
_MAX_RECORDING_FRAMES = 90_000
# The options only one experiment reads (the other would ignore them silently).
_ZONES_ONLY = ("frames", "seed", "recordings", "family", "walks")
_TIMING_ONLY = ("people", "changes", "perception")


def cmd_evaluate(args) -> int:
    check_threads(args.threads)
    if args.experiment == "timing":
        refuse_unused_options(args, _ZONES_ONLY, "an option of `evaluate zones`, not of timing")
        return cmd_evaluate_timing(args)
    refuse_unused_options(args, _TIMING_ONLY, "an option of `evaluate timing`, not of zones")
    if not 1 <= args.frames <= _MAX_RECORDING_FRAMES:
        raise ScenarioError(
            "command line", "frames", args.frames, f"must be in [1, {_MAX_RECORDING_FRAMES}]"
        )
    if not 1 <= args.recordings <= MAX_RECORDINGS:
        raise ScenarioError(
            "command line", "recordings", args.recordings, f"must be in [1, {MAX_RECORDINGS}]"
        )
    check_seed(args.seed)
    # Recording k's seed is SEED + k: the last one must be a seed too.
    check_seed(args.seed + args.recordings - 1, "--seed + --recordings - 1")
    base = load_scenario_args(args)  # no --scenario: the default cell (five cameras, fused)
    from barrierless.diagrams.safety_controller import uses_world_tracker  # deferred: drake

    if uses_world_tracker(base):
        return cmd_evaluate_fused(args, base)
    if args.walks != "halves":
        raise ScenarioError(
            "command line",
            "walks",
            args.walks,
            "the one-camera recordings walk on halves only (crossing needs a cell with several "
            "cameras, e.g. the default one)",
        )
    # Deferred: torch and the simulator.
    from barrierless.verification.evaluation_scenarios import make_evaluation_scenario
    from barrierless.verification.perception_eval import (
        evaluate_recordings,
        markdown_table,
        recording_cached,
        write_zone_report,
        zone_geometry,
    )

    seeds = list(range(args.seed, args.seed + args.recordings))
    scenarios = _drawn(
        seeds, lambda s: make_evaluation_scenario(seed=s, frames=args.frames, base=base)
    )
    prepare_detector(args, scenarios[0])
    _check_evaluation_seeds(args, scenarios[0], seeds)
    out = prepare_out_dir(args.out)
    recordings = []
    for k, (seed, scenario) in enumerate(zip(seeds, scenarios, strict=True)):
        if len(seeds) > 1 and not args.quiet:
            print(
                f"recording {k + 1}/{len(seeds)}: seed {seed}, {len(scenario.operators)} operators"
            )
        prefix = "" if args.family == "training" else f"{args.family}_"
        recordings.append(
            recording_cached(
                scenario,
                out / "recordings" / f"{prefix}seed_{seed}.json",
                progress=not args.quiet,
                family=args.family,
            )
        )
    metrics = {
        "family": args.family,
        **evaluate_recordings(recordings, seeds, zone_geometry(scenarios[0])),
    }
    write_zone_report(metrics, out, scenario=scenarios[0])
    print(markdown_table(metrics), end="")
    _print_summary(metrics, seeds, args, out)
    return 0


def _print_summary(metrics: dict, seeds: list[int], args, out: pathlib.Path) -> None:
    from barrierless.verification.posture_metrics import posture_line  # deferred: scipy
    from barrierless.verification.zone_metrics import ghost_line  # deferred: scipy

    d, t, e = metrics["detector"], metrics["tracking"], metrics["head_position_error_m"]
    print(f"detector: precision {100 * d['precision']:.2f} %, recall {100 * d['recall']:.2f} %")
    print(
        f"tracking: MOTA {100 * t['mota']:.2f} %, IDF1 {100 * t['idf1']:.2f} %, "
        f"{t['id_switches']} identity switches"
    )
    print(
        f"head position error: mean {100 * e['mean']:.2f} cm, 95th percentile {100 * e['p95']:.2f} cm"
    )
    split = e.get("per_person")
    if split and split["people"]:
        print(
            f"  of it, a constant offset per person: mean {100 * split['offset_mean']:.2f} cm, "
            f"max {100 * split['offset_max']:.2f} cm over {split['people']} people; "
            f"frame-to-frame spread about it: mean {100 * split['spread_mean']:.2f} cm"
        )
    g = metrics.get("ghosts")
    if g and g["ghost_pairs"]:
        print(ghost_line(g))
    postures = posture_line(metrics.get("postures"))
    if postures:
        print(postures)
    listed = metrics.get("errors")
    if listed:
        s = listed["summary"]
        print(
            f"missed pairs: {s['missed_pairs']} in {s['missed_runs']} runs, "
            f"{s['missed_pairs_at_entry']} of them as people came into view; each missed run "
            f"and ghost track in {out}/errors.md"
        )
    print(
        f"{len(seeds)} recording(s) (seeds {seeds[0]}..{seeds[-1]}, {args.family} family), "
        f"{metrics['frames']} frames, {metrics['pairs']} frame-operator pairs; report in {out}/"
    )


def cmd_evaluate_fused(args, base) -> int:
    """`evaluate zones` on a cell with several cameras (the fused chain): per camera and fused."""
    # Deferred: torch and the simulator.
    from barrierless.verification.covered_walks import make_covered_evaluation_scenario
    from barrierless.verification.fused_eval import (
        evaluate_fused_recordings,
        fused_markdown_table,
        fused_recording_cached,
    )
    from barrierless.verification.perception_eval import write_zone_report

    seeds = list(range(args.seed, args.seed + args.recordings))
    scenarios = _drawn(
        seeds,
        lambda s: make_covered_evaluation_scenario(
            seed=s, frames=args.frames, base=base, walks=args.walks
        ),
    )
    prepare_detector(args, scenarios[0])
    _check_evaluation_seeds(args, scenarios[0], seeds)
    out = prepare_out_dir(args.out)
    recordings = []
    for k, (seed, scenario) in enumerate(zip(seeds, scenarios, strict=True)):
        if not args.quiet:
            print(
                f"recording {k + 1}/{len(seeds)}: seed {seed}, {len(scenario.operators)} operators"
            )
        prefix = "fused_" if args.family == "training" else f"fused_{args.family}_"
        if args.walks != "halves":
            prefix += f"{args.walks}_"
        recordings.append(
            fused_recording_cached(
                scenario,
                out / "recordings" / f"{prefix}seed_{seed}.json",
                progress=not args.quiet,
                family=args.family,
            )
        )
    metrics = {"family": args.family, **evaluate_fused_recordings(recordings, base, seeds)}
    write_zone_report(metrics["fused"], out, scenario=scenarios[0])
    (out / "fused_metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    table = fused_markdown_table(metrics)
    (out / "fused_table.md").write_text(table)
    print(table, end="")
    _print_summary(metrics["fused"], seeds, args, out)
    return 0
