"""The paper's first experiment: zone classification on a synthetic recording, judged against the
scene's ground truth (see `verification.zone_metrics` for how frame-operator pairs count)."""

import dataclasses
import hashlib
import json
import os
import pathlib

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.sensors import ImageDepth16U, ImageLabel16I

from barrierless.diagrams.safety_controller import robot_model
from barrierless.diagrams.simulate import simulate
from barrierless.models import resolve_weights_path
from barrierless.scenario import Scenario, scenario_ssm, scene_cameras
from barrierless.scenario_loading import scenario_to_yaml
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import FIRST_OPERATOR_LABEL, STATE_SIZE
from barrierless.systems.pinhole import (
    project_points,
)
from barrierless.verification.detection_metrics import IN_VIEW_VISIBLE_FRACTION
from barrierless.verification.error_listing import error_listing, error_listing_markdown
from barrierless.verification.heldout.bodies import operator_bodies
from barrierless.verification.heldout.noise import kinect_like
from barrierless.verification.posture_metrics import posture_split
from barrierless.verification.zone_metrics import (
    ALLOWANCE_BANDS_M,
    LABELS,
    PAPER_TABLE_IV,
    ZONES,
    FrameRecord,
    ZoneGeometry,
    confusion_matrix,
    detection_metrics,
    ghost_causes,
    per_zone_metrics,
    position_error_split,
    position_errors,
    record_from_json,
    record_to_json,
    tracking_metrics_many,
    zone_clustered_bounds,
    zone_confidence_bounds,
    zone_pairs,
)
from barrierless.zone_names import ZONE_NAMES, classify_distances

# A little after the tracker's update, so the probe sees the frame it processed.
_PROBE_DELAY = 1.0 / 1024


def _zone_names(d: np.ndarray, S_a: float, S_b: float) -> list[str]:
    return [ZONE_NAMES[int(z)] for z in classify_distances(d, S_a=S_a, S_b=S_b)]


def head_views(
    labels: np.ndarray, K: np.ndarray, X_WC, head_tops: np.ndarray, head_radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How one camera sees each operator's head.

    Args:
        labels: (H, W) the camera's label image (operator i is FIRST_OPERATOR_LABEL + i).
        K: (3, 3) intrinsics.
        X_WC: the camera's depth frame in the world.
        head_tops: (N, 3) head-top points [x, y, height], world, m.
        head_radius: (N,) head radii, m.

    Returns:
        (N, 2) projected head centres px, (N,) projected head radii px, (N,) the share of each
        head disc that shows the operator's label (not clipped: overlapping labels count).
    """
    n = len(head_tops)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    head_radius = np.asarray(head_radius, dtype=float)
    head_centres = np.column_stack(
        [head_tops[:, 0], head_tops[:, 1], head_tops[:, 2] - head_radius]
    )
    uv = project_points(K, X_WC, head_centres)
    depth = (X_WC.inverse().multiply(head_centres.T))[2]
    radius_px = K[0, 0] * head_radius / np.maximum(depth, 1e-6)
    height, width = labels.shape
    visible = np.zeros(n)
    for i in range(n):
        u, v, r = uv[i, 0], uv[i, 1], radius_px[i]
        if depth[i] <= 0:
            continue
        box = (
            slice(max(0, int(v - r)), max(0, min(height, int(v + r) + 2))),
            slice(max(0, int(u - r)), max(0, min(width, int(u + r) + 2))),
        )
        rows = np.arange(box[0].start, box[0].stop)[:, None]
        cols = np.arange(box[1].start, box[1].stop)[None, :]
        disc = (rows - v) ** 2 + (cols - u) ** 2 <= r * r
        visible[i] = np.sum(disc & (labels[box] == FIRST_OPERATOR_LABEL + i)) / (np.pi * r * r)
    return uv, radius_px, visible


class PerceptionProbe(WitnessFreeLeafSystem):
    """Records, for every camera frame, the truth and what the perception chain made of it.

    A judge, not part of the safety function: its records accumulate in ``records``.

    .. pydrake_system::
        name: PerceptionProbe
        input_ports:
        - true_states
        - label_image
        - detections
        - estimates
    """

    def __init__(
        self, *, scenario: Scenario, K: np.ndarray, X_WC, p_WBase_xy, period: float, offset: float
    ):
        super().__init__()
        self._n = len(scenario.operators)
        self._head_radius = np.array([op.head_radius for op in scenario.operators])
        self._K = np.asarray(K)
        self._X_WC = X_WC
        self._p_WBase_xy = np.asarray(p_WBase_xy)
        ssm = scenario_ssm(scenario)
        self._S_a, self._S_b = ssm.S_a_m, ssm.S_b_m
        # The detector's detections: with the tracker's low-score continuation the chain
        # passes on lower ones too, which only feed tracks (not a detector figure).
        self._score_threshold = scenario.perception_config.detector.score_threshold
        self._true_port = self.DeclareVectorInputPort("true_states", STATE_SIZE * self._n)
        self._label_port = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(ImageLabel16I())
        )
        self._det_port = self.DeclareAbstractInputPort(
            "detections", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._est_port = self.DeclareAbstractInputPort(
            "estimates", AbstractValue.Make(np.zeros((0, 7)))
        )
        self.records: list[FrameRecord] = []
        self.DeclarePeriodicPublishEvent(period, offset, self._Record)

    def _Record(self, context):
        states = self._true_port.Eval(context).reshape(self._n, STATE_SIZE)
        labels = np.asarray(self._label_port.Eval(context).data)[:, :, 0]
        uv, radius_px, visible = head_views(
            labels, self._K, self._X_WC, states[:, 0:3], self._head_radius
        )
        d_true = np.linalg.norm(states[:, 0:2] - self._p_WBase_xy, axis=1)
        estimates = np.asarray(self._est_port.Eval(context)).reshape(-1, 7)
        d_est = np.linalg.norm(estimates[:, 1:3] - self._p_WBase_xy, axis=1)
        detections = np.asarray(self._det_port.Eval(context)).reshape(-1, 3)
        self.records.append(
            FrameRecord(
                time=context.get_time(),
                true_xy=states[:, 0:2].copy(),
                true_zone=_zone_names(d_true, self._S_a, self._S_b),
                in_view=visible >= IN_VIEW_VISIBLE_FRACTION,
                true_uv=uv,
                visible_fraction=np.minimum(visible, 1.0),
                radius_px=radius_px,
                detections=detections[detections[:, 2] >= self._score_threshold].copy(),
                track_ids=estimates[:, 0].astype(int),
                track_xy=estimates[:, 1:3].copy(),
                track_zone=_zone_names(d_est, self._S_a, self._S_b),
                track_predicted=estimates[:, 4] > 0.5,
                true_height=states[:, 2].copy(),
                track_height=estimates[:, 3].copy(),
            )
        )


FAMILIES = ("training", "heldout", "heldout_noise")
"""Scene families the operators can be drawn in: ``training`` the cell's own cylinder-and-sphere
operators (what the detector's training family includes), ``heldout`` the held-out family's
anthropometric mesh bodies (`barrierless.verification.heldout.bodies`) seen through the cell's
Kinect error model, ``heldout_noise`` the same bodies seen through the held-out family's own
depth errors (`barrierless.verification.heldout.noise.kinect_like`), which share no code with
the error models the detector was trained on."""


def scene_family(family: str) -> dict:
    """What the station draws for a family: the ``operator_bodies`` and ``depth_errors``
    keywords of :func:`~barrierless.diagrams.simulate.simulate` (None: the cell's own)."""
    if family not in FAMILIES:
        raise ValueError(f"family={family!r} must be one of {FAMILIES}")
    if family == "training":
        return {"operator_bodies": None, "depth_errors": None}
    return {
        "operator_bodies": operator_bodies,
        "depth_errors": kinect_like if family == "heldout_noise" else None,
    }


def record_perception(
    scenario: Scenario, *, progress: bool = False, family: str = "training"
) -> list[FrameRecord]:
    """Simulates the cell of a rendered-perception scenario and records every camera frame,
    with the operators drawn as the scene ``family`` (see :data:`FAMILIES`) draws them."""
    looks = scene_family(family)
    holder = {}

    def add_probe(builder, cell):
        holder["probe"] = add_perception_probe(builder, cell, scenario)

    simulate(scenario=scenario, progress=progress, prebuild_callback=add_probe, **looks)
    return holder["probe"].records


def _one_camera_chain(cell):
    """The cell's one-camera perception chain; a clear error for the fused chain."""
    if cell.perception is None:
        raise ValueError(
            "the perception evaluation runs on the one-camera chain (SORT in the image); this "
            f"scenario has {len(scene_cameras(cell.scenario))} camera(s) with "
            f"perception_config.fusion={cell.scenario.perception_config.fusion!r} (the fused "
            "world tracker): record it with verification.fused_eval (evaluate zones does so "
            "for such a scenario)"
        )
    return cell.perception


def add_perception_probe(builder, cell, scenario: Scenario) -> PerceptionProbe:
    """Adds a PerceptionProbe to a cell being built (a ``prebuild_callback``), fed the truth at
    each capture and the chain's label image, detections and estimates; returns it."""
    chain = _one_camera_chain(cell)
    probe = builder.AddSystem(
        PerceptionProbe(
            scenario=scenario,
            K=chain.K,
            X_WC=chain.X_WC,
            p_WBase_xy=cell.p_WBase[:2],
            period=1.0 / scenario.camera.fps,
            offset=scenario.camera.capture_offset
            + scenario.perception_config.processing_latency
            + _PROBE_DELAY,
        )
    )
    probe.set_name("perception_probe")
    # The truth of a frame is the scene at its capture time (what the camera rendered), not
    # at the probe's later evaluation time.
    at_capture = builder.AddSystem(
        ZeroOrderHold(
            1.0 / scenario.camera.fps,
            STATE_SIZE * len(scenario.operators),
            scenario.camera.capture_offset,
        )
    )
    at_capture.set_name("truth_at_capture")
    builder.Connect(
        cell.station.GetOutputPort("operators.true_states"), at_capture.get_input_port()
    )
    builder.Connect(at_capture.get_output_port(), probe.GetInputPort("true_states"))
    builder.Connect(chain.label_image, probe.GetInputPort("label_image"))
    builder.Connect(chain.detections, probe.GetInputPort("detections"))
    builder.Connect(chain.estimates, probe.GetInputPort("estimates"))
    return probe


def add_depth_grabber(builder, cell, scenario: Scenario):
    """Adds a system to a cell being built that keeps every noisy depth frame (its ``frames``
    list, uint16 mm) just after each capture; returns it."""
    grabber = builder.AddSystem(
        _DepthGrabber(
            period=1.0 / scenario.camera.fps,
            offset=scenario.camera.capture_offset + _PROBE_DELAY,
        )
    )
    builder.Connect(_one_camera_chain(cell).depth_image, grabber.GetInputPort("depth_image_16u"))
    return grabber


def evaluate_records(records: list[FrameRecord]) -> dict:
    """All perception metrics of a recording."""
    return evaluate_recordings([records])


def evaluate_recordings(
    recordings: list[list[FrameRecord]],
    seeds: list[int] | None = None,
    geometry: ZoneGeometry | None = None,
    *,
    list_errors: bool = True,
    postures: bool = True,
) -> dict:
    """All perception metrics, pooled over the frames of several recordings (tracking: one
    motmetrics accumulator per recording), with 95 % lower confidence bounds on the per-zone
    precision and recall; with more than one recording also each one's zone metrics. With the
    zones' ``geometry``, also the zone tables with a position allowance at the boundaries
    (``zones_with_allowance``, one per band of :data:`ALLOWANCE_BANDS_M`; see
    `barrierless.verification.zone_metrics`), beside the strict one. With ``list_errors``,
    also every missed run, ghost track and confused person (``errors``,
    `verification.error_listing`). With ``postures``, also the pairs by posture (``postures``,
    when some person crouched; `verification.posture_metrics`)."""
    records = [r for recording in recordings for r in recording]
    pairs = [pair for r in records for pair in zone_pairs(r)]
    matrix = confusion_matrix(pairs)
    errors = position_errors(records)
    metrics = {
        "recordings": len(recordings),
        "frames": len(records),
        "pairs": len(pairs),
        "zones": per_zone_metrics(matrix),
        "zones_95_lower_bound": zone_confidence_bounds(matrix),
        "confusion_matrix": {
            "labels": list(LABELS),
            "rows_true_columns_predicted": matrix.tolist(),
        },
        "detector": detection_metrics(records),
        "ghosts": ghost_causes(records, geometry),
        "tracking": tracking_metrics_many(recordings),
        "head_position_error_m": {
            "mean": float(errors.mean()) if errors.size else float("nan"),
            "p95": float(np.percentile(errors, 95)) if errors.size else float("nan"),
            "max": float(errors.max()) if errors.size else float("nan"),
            "samples": int(errors.size),
            "per_person": position_error_split(recordings),
        },
    }
    split = posture_split(recordings) if postures else None
    if split is not None:
        metrics["postures"] = split
    if list_errors:
        metrics["errors"] = error_listing(recordings, seeds)
    if geometry is not None:
        metrics["zones_with_allowance"] = [
            allowance_metrics(recordings, geometry, band) for band in ALLOWANCE_BANDS_M
        ]
    if len(recordings) > 1:
        metrics["per_recording"] = []
        matrices = [
            confusion_matrix([pair for r in recording for pair in zone_pairs(r)])
            for recording in recordings
        ]
        # A recording's frames share its people (a head's position error is much the same in
        # all of them): with the recordings as clusters, the bounds that do not take frames as
        # independent.
        metrics["zones_95_lower_bound_clustered"] = zone_clustered_bounds(matrices)
        for k, (recording, one) in enumerate(zip(recordings, matrices, strict=True)):
            metrics["per_recording"].append(
                {
                    "seed": seeds[k] if seeds else k,
                    "frames": len(recording),
                    "pairs": int(one.sum()),
                    "zones": per_zone_metrics(one),
                    "confusion_matrix": one.tolist(),
                }
            )
    return metrics


def zone_geometry(scenario: Scenario) -> ZoneGeometry:
    """The zones' geometry of a cell: its robot base and zone radii (as the probe uses them)."""
    ssm = scenario_ssm(scenario)
    p_WBase_xy = np.asarray(robot_model(scenario).p_WBase[:2], dtype=float)
    return ZoneGeometry(p_WBase_xy=p_WBase_xy, S_a=ssm.S_a_m, S_b=ssm.S_b_m)


def allowance_metrics(
    recordings: list[list[FrameRecord]], geometry: ZoneGeometry, band_m: float
) -> dict:
    """The zone table of ``recordings`` with a position allowance of ``band_m`` at the
    boundaries: per-zone metrics, confusion matrix, pooled and (with more than one recording)
    clustered 95 % lower bounds."""
    matrices = [
        confusion_matrix([pair for r in recording for pair in zone_pairs(r, (geometry, band_m))])
        for recording in recordings
    ]
    matrix = np.sum(matrices, axis=0)
    result = {
        "band_m": float(band_m),
        "zones": per_zone_metrics(matrix),
        "zones_95_lower_bound": zone_confidence_bounds(matrix),
        "rows_true_columns_predicted": matrix.tolist(),
    }
    if len(recordings) > 1:
        result["zones_95_lower_bound_clustered"] = zone_clustered_bounds(matrices)
    return result


def recording_cached(
    scenario: Scenario, cache: pathlib.Path, *, progress: bool = False, family: str = "training"
) -> list[FrameRecord]:
    """:func:`record_perception`, kept in the JSON file `cache`: a file holding the records of
    the same scenario and detector weights (their SHA-256) is read instead of simulating again
    (an interrupted multi-recording evaluation resumes where it stopped). The file is written
    atomically. A change of code is not seen: delete the folder after one."""

    return cached_json(
        cache,
        key=recording_key(scenario, family),
        field="records",
        simulate=lambda: record_perception(scenario, progress=progress, family=family),
        to_json=record_to_json,
        from_json=record_from_json,
    )


def recording_key(scenario: Scenario, family: str, tag: str = "") -> str:
    """What a cached recording must match: the scenario, the detector weights' SHA-256, the
    family that drew the operators and a ``tag`` naming the kind of recording."""
    weights = resolve_weights_path(scenario.perception_config.detector.weights)
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    key = f"{scenario_to_yaml(scenario)}\n# detector weights sha256 {digest}\n{tag}"
    if family != "training":
        key += f"# operators drawn by the {family} family\n"
    return key


def cached_json(cache: pathlib.Path, *, key: str, field: str, simulate, to_json, from_json) -> list:
    """The items of the JSON file ``cache`` when its ``scenario`` entry equals ``key``; else
    ``simulate()``'s, written there atomically (``{"scenario": key, field: [to_json(item)]}``)."""
    if cache.exists():
        try:
            data = json.loads(cache.read_text())
            if data.get("scenario") == key:
                return [from_json(item) for item in data[field]]
        except (ValueError, KeyError, TypeError):
            pass  # unreadable or from an older layout: simulate again and overwrite
    items = simulate()
    cache.parent.mkdir(parents=True, exist_ok=True)
    partial = cache.with_name(cache.name + f".{os.getpid()}.partial")
    partial.write_text(json.dumps({"scenario": key, field: [to_json(item) for item in items]}))
    os.replace(partial, cache)
    return items


def markdown_table(metrics: dict) -> str:
    """The per-zone metrics beside the paper's Table IV, with the 95 % lower bounds."""
    lines = [
        "| measure | green (ours) | green (paper) | yellow (ours) | yellow (paper) | red (ours) | red (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for measure in ("accuracy", "precision", "recall", "f1"):
        cells = []
        for zone in ZONES:
            ours = metrics["zones"][zone][measure]
            cells += [f"{100 * ours:.1f} %", f"{100 * PAPER_TABLE_IV[zone][measure]:.1f} %"]
        lines.append(f"| {measure} | " + " | ".join(cells) + " |")
    for key, label in (
        ("zones_95_lower_bound", "95 % lower bound"),
        ("zones_95_lower_bound_clustered", "95 % lower bound, recordings as clusters"),
    ):
        bounds = metrics.get(key)
        if not bounds:
            continue
        for measure in ("precision", "recall"):
            cells = []
            for zone in ZONES:
                cells += [f"{100 * bounds[zone][measure]:.1f} %", "-"]
            lines.append(f"| {measure}, {label} | " + " | ".join(cells) + " |")
    lines += allowance_table_lines(metrics.get("zones_with_allowance"))
    return "\n".join(lines) + "\n"


def allowance_table_lines(allowances: list[dict] | None) -> list[str]:
    """The markdown lines of the zone tables with a position allowance (``zones_with_allowance``
    of :func:`evaluate_recordings`), a blank line first; none without them."""
    lines = []
    if allowances:
        lines += [
            "",
            "With a position allowance at the zone boundaries (a person within the band of a "
            "boundary, seen in the zone on its other side, counts as seen in his own zone; "
            "misses and ghosts as above). Precision / recall (95 % lower bounds, pooled; "
            "clustered):",
            "",
            "| allowance | green | yellow | red |",
            "|---|---|---|---|",
        ]
        for entry in allowances:
            cells = []
            for zone in ZONES:
                value, pooled = entry["zones"][zone], entry["zones_95_lower_bound"][zone]
                clustered = entry.get("zones_95_lower_bound_clustered", {}).get(zone)
                bounds = [pooled] + ([clustered] if clustered else [])
                cells.append(
                    " / ".join(
                        f"{100 * value[m]:.2f} % ("
                        + "; ".join(f"{100 * b[m]:.2f}" for b in bounds)
                        + ")"
                        for m in ("precision", "recall")
                    )
                )
            lines.append(f"| {100 * entry['band_m']:g} cm | " + " | ".join(cells) + " |")
    return lines


def plot_confusion(metrics: dict, path: pathlib.Path) -> None:
    """The zone confusion matrix as a PNG."""
    # Imported and set here, not at import time: importing a module selects no backend.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    matrix = np.asarray(metrics["confusion_matrix"]["rows_true_columns_predicted"])
    fig, ax = plt.subplots(figsize=(5, 4.4))
    ax.imshow(np.log1p(matrix), cmap="Blues")
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            ax.text(j, i, str(matrix[i, j]), ha="center", va="center", fontsize=10)
    ax.set_xticks(range(len(LABELS)), LABELS)
    ax.set_yticks(range(len(LABELS)), LABELS)
    ax.set_xlabel("predicted zone")
    ax.set_ylabel("true zone")
    recordings = metrics.get("recordings", 1)
    ax.set_title(
        f"Zone confusion, {recordings} recording{'s' if recordings > 1 else ''}, "
        f"{metrics['frames']} frames, {metrics['pairs']} pairs",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_zone_report(metrics: dict, out: pathlib.Path, *, scenario: Scenario) -> None:
    """zone_metrics.json (the per-zone fractions), perception_metrics.json (everything),
    zone_table.md, errors.md (every missed run and ghost track, `verification.error_listing`),
    confusion_matrix.png and the scenario (of the first recording)."""
    out.mkdir(parents=True, exist_ok=True)
    zone_only = {
        zone: {k: metrics["zones"][zone][k] for k in ("accuracy", "precision", "recall", "f1")}
        for zone in ZONES
    }
    (out / "zone_metrics.json").write_text(json.dumps(zone_only, indent=2) + "\n")
    (out / "perception_metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    (out / "zone_table.md").write_text(markdown_table(metrics))
    if "errors" in metrics:
        (out / "errors.md").write_text(error_listing_markdown(metrics["errors"]))
    (out / "scenario.yaml").write_text(scenario_to_yaml(scenario))
    plot_confusion(metrics, out / "confusion_matrix.png")


@dataclasses.dataclass
class DepthRecording:
    """Depth frames of a run and the camera pose they were taken from."""

    depth_mm: list[np.ndarray]
    X_WC: object
    p_WBase_xy: np.ndarray


class _DepthGrabber(WitnessFreeLeafSystem):
    def __init__(self, *, period: float, offset: float):
        super().__init__()
        self._port = self.DeclareAbstractInputPort(
            "depth_image_16u", AbstractValue.Make(ImageDepth16U())
        )
        self.frames: list[np.ndarray] = []
        self.DeclarePeriodicPublishEvent(period, offset, self._Grab)

    def _Grab(self, context):
        self.frames.append(np.array(self._port.Eval(context).data)[:, :, 0].copy())


def record_depth_frames(scenario: Scenario) -> DepthRecording:
    """Simulates a rendered-perception scenario and keeps every noisy depth frame (uint16 mm)."""
    holder = {}

    def add_grabber(builder, cell):
        holder["grabber"], holder["cell"] = add_depth_grabber(builder, cell, scenario), cell

    simulate(scenario=scenario, prebuild_callback=add_grabber)
    cell = holder["cell"]
    return DepthRecording(
        depth_mm=holder["grabber"].frames,
        X_WC=cell.perception.X_WC,
        p_WBase_xy=cell.p_WBase[:2],
    )
