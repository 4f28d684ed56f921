"""Zone classification on a cell with several cameras, per camera and fused: the recordings
(the operators' walks are `verification.covered_walks`), the probe that records them, and their
evaluation (the metrics are `verification.fused_metrics`)."""

from __future__ import annotations

import pathlib

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.sensors import ImageLabel16I

from barrierless.diagrams.fused_perception import cell_geometry, fused_thresholds
from barrierless.diagrams.safety_controller import robot_model, uses_world_tracker
from barrierless.diagrams.simulate import simulate
from barrierless.diagrams.station import label_port_name
from barrierless.scenario import Scenario, camera_rate, scenario_ssm, scene_cameras
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.world_tracker import HEAD_COLUMNS, WORLD_TRACK_COLUMNS
from barrierless.verification.fused_metrics import (
    FusedFrame,
    ZoneGeometry,
    camera_records,
    fused_frame_from_json,
    fused_frame_to_json,
    fused_record,
    handover_metrics,
)
from barrierless.verification.perception_eval import (
    _PROBE_DELAY,
    allowance_table_lines,
    cached_json,
    evaluate_recordings,
    head_views,
    recording_key,
    scene_family,
)
from barrierless.verification.zone_metrics import detection_metrics, ghost_line


class FusedPerceptionProbe(WitnessFreeLeafSystem):
    """Records, for every frame-set, the truth, each camera's view of the heads, the world heads
    and the fused tracks (a judge, not part of the safety function; its ``frames`` accumulate).

    .. pydrake_system::
        name: FusedPerceptionProbe
        input_ports:
        - true_states
        - label_image_0
        - ...
        - heads
        - tracks
    """

    def __init__(self, *, scenario: Scenario, cameras, period: float, offset: float):
        super().__init__()
        self._n = len(scenario.operators)
        self._head_radius = np.array([op.head_radius for op in scenario.operators])
        self._cameras = [(np.asarray(K), X_WC) for K, X_WC in cameras]
        self._true_port = self.DeclareVectorInputPort("true_states", STATE_SIZE * self._n)
        self._label_ports = [
            self.DeclareAbstractInputPort(f"label_image_{k}", AbstractValue.Make(ImageLabel16I()))
            for k in range(len(cameras))
        ]
        self._heads_port = self.DeclareAbstractInputPort(
            "heads", AbstractValue.Make(np.zeros((0, len(HEAD_COLUMNS))))
        )
        self._tracks_port = self.DeclareAbstractInputPort(
            "tracks", AbstractValue.Make(np.zeros((0, len(WORLD_TRACK_COLUMNS))))
        )
        self.frames: list[FusedFrame] = []
        self.DeclarePeriodicPublishEvent(period, offset, self._Record)

    def _Record(self, context):
        states = self._true_port.Eval(context).reshape(self._n, STATE_SIZE)
        views = []
        for (K, X_WC), port in zip(self._cameras, self._label_ports, strict=True):
            labels = np.asarray(port.Eval(context).data)[:, :, 0]
            views.append(head_views(labels, K, X_WC, states[:, 0:3], self._head_radius))
        self.frames.append(
            FusedFrame(
                time=context.get_time(),
                true_xy=states[:, 0:2].copy(),
                true_height=states[:, 2].copy(),
                true_uv=np.array([v[0] for v in views]).reshape(len(views), self._n, 2),
                visible_fraction=np.minimum(np.array([v[2] for v in views]), 1.0).reshape(
                    len(views), self._n
                ),
                radius_px=np.array([v[1] for v in views]).reshape(len(views), self._n),
                heads=np.asarray(self._heads_port.Eval(context)).copy(),
                tracks=np.asarray(self._tracks_port.Eval(context)).copy(),
            )
        )


def add_fused_perception_probe(builder, cell, scenario: Scenario) -> FusedPerceptionProbe:
    """Adds a FusedPerceptionProbe to a cell being built (a ``prebuild_callback``) that runs the
    fused chain; returns it."""
    if not uses_world_tracker(scenario):
        raise ValueError(
            "the multi-camera evaluation runs on the fused chain (the world tracker); this "
            f"scenario has {len(scene_cameras(scenario))} camera and perception_config.fusion="
            f"{scenario.perception_config.fusion!r}"
        )
    names = [entry.config.name for entry in scene_cameras(scenario)]
    fps, capture_offset = camera_rate(scenario)
    probe = builder.AddSystem(
        FusedPerceptionProbe(
            scenario=scenario,
            cameras=[cell.robot.camera_poses[name] for name in names],
            period=1.0 / fps,
            offset=capture_offset + scenario.perception_config.processing_latency + _PROBE_DELAY,
        )
    )
    probe.set_name("fused_perception_probe")
    at_capture = builder.AddSystem(
        ZeroOrderHold(1.0 / fps, STATE_SIZE * len(scenario.operators), capture_offset)
    )
    at_capture.set_name("truth_at_capture")
    builder.Connect(
        cell.station.GetOutputPort("operators.true_states"), at_capture.get_input_port()
    )
    builder.Connect(at_capture.get_output_port(), probe.GetInputPort("true_states"))
    for k, name in enumerate(names):
        builder.Connect(
            cell.station.GetOutputPort(label_port_name(name)),
            probe.GetInputPort(f"label_image_{k}"),
        )
    builder.Connect(cell.controller.GetOutputPort("perception.heads"), probe.GetInputPort("heads"))
    builder.Connect(
        cell.controller.GetOutputPort("perception.tracks"), probe.GetInputPort("tracks")
    )
    return probe


def record_fused_perception(
    scenario: Scenario, *, progress: bool = False, family: str = "training"
) -> list[FusedFrame]:
    """Simulates a rendered-perception cell with the fused chain; every frame-set's record."""
    holder = {}

    def add_probe(builder, cell):
        holder["probe"] = add_fused_perception_probe(builder, cell, scenario)

    simulate(
        scenario=scenario,
        progress=progress,
        prebuild_callback=add_probe,
        **scene_family(family),
    )
    return holder["probe"].frames


def fused_recording_cached(
    scenario: Scenario, cache: pathlib.Path, *, progress: bool = False, family: str = "training"
) -> list[FusedFrame]:
    """:func:`record_fused_perception`, kept in the JSON file `cache` (as
    `perception_eval.recording_cached`: read back when the scenario and the detector weights
    are the same; a change of code is not seen)."""
    return cached_json(
        cache,
        key=recording_key(scenario, family, "# fused\n"),
        field="frames",
        simulate=lambda: record_fused_perception(scenario, progress=progress, family=family),
        to_json=fused_frame_to_json,
        from_json=fused_frame_from_json,
    )


def evaluate_fused_recordings(
    recordings: list[list[FusedFrame]], scenario: Scenario, seeds: list[int] | None = None
) -> dict:
    """The zone table, detector, tracking and head position metrics, fused and per camera,
    pooled over several recordings of one cell (`scenario`: its cameras, zones and world
    tracker settings), and the hand-overs with their identity switches.

    Returns:
        ``{"fused": ..., "cameras": {name: ...}, "handovers": ...}``; each of ``fused`` and the
        cameras' entries as :func:`perception_eval.evaluate_recordings` gives them. The fused
        detector entry pools the cameras' detections (each against the heads in its view).
    """
    ssm = scenario_ssm(scenario)
    model = robot_model(scenario)
    cell = cell_geometry(scenario, model)
    geometry = ZoneGeometry(p_WBase_xy=cell.p_WBase_xy, S_a=ssm.S_a_m, S_b=ssm.S_b_m)
    names = [entry.config.name for entry in scene_cameras(scenario)]
    period = 1.0 / camera_rate(scenario)[0]
    config = scenario.perception_config.world_tracker
    # With low-score continuation the heads include ones under the detector's threshold: they
    # feed tracks only, and are no detector figure (as in the one-camera chain).
    start_score = fused_thresholds(scenario)[1]
    fused = [[fused_record(f, geometry) for f in frames] for frames in recordings]
    per_camera = {
        name: [
            camera_records(
                frames,
                c,
                geometry,
                config=config,
                cell=cell,
                period=period,
                start_score=start_score,
            )
            for frames in recordings
        ]
        for c, name in enumerate(names)
    }
    metrics = {"fused": evaluate_recordings(fused, seeds, geometry)}
    metrics["fused"]["detector"] = detection_metrics(
        [r for recs in per_camera.values() for recording in recs for r in recording]
    )
    metrics["cameras"] = {}
    for name, recs in per_camera.items():
        # The fused chain's errors and postures are the ones listed: no error listing and no
        # posture split per camera.
        one = evaluate_recordings(recs, seeds, geometry, list_errors=False, postures=False)
        one.pop("per_recording", None)
        metrics["cameras"][name] = one
    handovers = [
        handover_metrics(frames, records) for frames, records in zip(recordings, fused, strict=True)
    ]
    metrics["handovers"] = {
        "handovers": sum(h["handovers"] for h in handovers),
        "people_handed_over": sum(h["people_handed_over"] for h in handovers),
        "id_switches": sum(h["id_switches"] for h in handovers),
        "id_switches_at_handovers": sum(h["id_switches_at_handovers"] for h in handovers),
        "window_frames": handovers[0]["window_frames"] if handovers else 0,
        "switches": [
            {"seed": seeds[k] if seeds else k, **s}
            for k, h in enumerate(handovers)
            for s in h["switches"]
        ],
    }
    return metrics


def _percent(x: float) -> str:
    return f"{100 * x:.2f} %" if np.isfinite(x) else "-"


def fused_markdown_table(metrics: dict) -> str:
    """One row per view (fused, then each camera): pairs, precision and recall per zone with
    their 95 % lower bounds, detector precision / recall, MOTA, IDF1, identity switches; then
    the fused bounds with the recordings as clusters (several recordings) and the hand-overs."""
    lines = [
        "| view | pairs | green P / R (95 % lower bounds) | yellow P / R | red P / R "
        "| detector P / R | MOTA | IDF1 | id switches |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    views = [("fused", metrics["fused"])] + list(metrics["cameras"].items())
    for name, m in views:
        cells = []
        for zone in ("green", "yellow", "red"):
            z, b = m["zones"][zone], m["zones_95_lower_bound"][zone]
            cells.append(
                f"{_percent(z['precision'])} / {_percent(z['recall'])} "
                f"({_percent(b['precision'])} / {_percent(b['recall'])})"
            )
        d, t = m["detector"], m["tracking"]
        lines.append(
            f"| {name} | {m['pairs']} | "
            + " | ".join(cells)
            + f" | {_percent(d['precision'])} / {_percent(d['recall'])} | {_percent(t['mota'])} "
            f"| {_percent(t['idf1'])} | {t['id_switches']} |"
        )
    clustered = metrics["fused"].get("zones_95_lower_bound_clustered")
    if clustered:
        lines.append("")
        lines.append(
            "Fused, 95 % lower bounds with the recordings as clusters (P / R): "
            + "; ".join(
                f"{zone} {_percent(clustered[zone]['precision'])} / "
                f"{_percent(clustered[zone]['recall'])}"
                for zone in ("green", "yellow", "red")
            )
            + "."
        )
    fused_allowance = allowance_table_lines(metrics["fused"].get("zones_with_allowance"))
    if fused_allowance:
        lines += [fused_allowance[0], "Fused. " + fused_allowance[1], *fused_allowance[2:]]
    ghosts = metrics["fused"].get("ghosts")
    if ghosts and ghosts["ghost_pairs"]:
        lines += ["", "Fused " + ghost_line(ghosts) + "."]
    h = metrics["handovers"]
    lines.append("")
    lines.append(
        f"Hand-overs: {h['handovers']} (of {h['people_handed_over']} people); identity switches "
        f"of the fused tracks {h['id_switches']}, at a hand-over (within {h['window_frames']} "
        f"frames) {h['id_switches_at_handovers']}."
    )
    return "\n".join(lines) + "\n"
