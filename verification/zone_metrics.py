"""Perception metrics on per-frame records: zone classification per zone, detection precision and
recall, tracking MOTA / IDF1 and head position error. Pure functions (tested on hand-built
frames); `verification.perception_eval` produces the records from a simulated recording.

How a frame-operator pair is counted (the unit of the zone table):

1. A *frame* is one camera frame, evaluated when the tracker has processed it.
2. A ground-truth operator is *in view* in a frame when at least ``IN_VIEW_VISIBLE_FRACTION``
   (`verification.detection_metrics`, 0.5) of its head disc is visible in the label image (what
   a person labelling the frames would mark; a head centred outside the image shows at most
   about half its disc).
3. Reported tracks (coasting ones included) are matched one-to-one to the ground-truth
   operators of the frame (all of them, in view or not) by the Hungarian algorithm on the
   horizontal distance between estimated and true head positions, pairs farther than
   ``MATCH_RADIUS_M`` apart not allowed.
4. Pairs: every in-view operator gives one pair (true zone, predicted zone), the predicted zone
   being the zone of its matched track or ``none`` when no track matched (a miss); every track
   matched to no operator at all gives a pair (``none``, its zone) (a ghost). A track matched
   to an operator who is not in view (e.g. coasting just past the image border) is correct but
   not counted.
5. Per zone Z, one-vs-rest over all pairs: TP = true Z and predicted Z; FN = true Z, predicted
   not Z; FP = predicted Z, true not Z; TN = the rest. accuracy = (TP + TN) / pairs, precision
   = TP / (TP + FP), recall = TP / (TP + FN), F1 their harmonic mean.

**With a position allowance** (:func:`zone_pairs` with ``allowance``; the tables beside the
strict one, never instead of it): an in-view operator seen in the zone on the other side of a
boundary (S_a or S_b) counts as seen in his true zone when his true and his seen distance from
the robot base both lie within ``band_m`` of that boundary and within ``band_m`` of each other.
This is how ISO/TS 15066 treats a sensor's position error: the allowance Z_d is added to the
protective distance, so a person within Z_d of a boundary, measured within Z_d of where he is,
may be seen on either side of it. Misses and ghosts count as before.
"""

import dataclasses

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import beta
from scipy.stats import t as student_t

from barrierless.verification.detection_metrics import match_detections
from barrierless.zone_names import ZONE_NAMES, ZONE_ORDER, classify_distances

ZONES = ZONE_ORDER
NONE = "none"
LABELS = (*ZONES, NONE)
MATCH_RADIUS_M = 0.5

# The paper's Table IV (green / yellow / red), fractions.
PAPER_TABLE_IV = {
    "green": {"accuracy": 0.856, "precision": 0.977, "recall": 0.574, "f1": 0.723},
    "yellow": {"accuracy": 0.919, "precision": 0.994, "recall": 0.819, "f1": 0.898},
    "red": {"accuracy": 0.979, "precision": 0.995, "recall": 0.915, "f1": 0.953},
}


# The allowances the reports show beside the strict table, m: about the head position's mean
# error on held-out bodies (0.9-1.2 cm), its 95th percentile (1.9-2.5 cm), the Z_d of the
# shipped six_camera_cell (3 cm: above every per-person offset measured), its target (5 cm).
ALLOWANCE_BANDS_M = (0.01, 0.02, 0.03, 0.05)


@dataclasses.dataclass
class ZoneGeometry:
    """What turns a world position into a zone name.

    Attributes:
        p_WBase_xy: the robot base, m.
        S_a: the red zone's outer radius, m.
        S_b: the yellow zone's outer radius, m.
    """

    p_WBase_xy: np.ndarray
    S_a: float
    S_b: float

    def distances(self, xy: np.ndarray) -> np.ndarray:
        """Horizontal distances of world positions (N, 2) from the robot base, m."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.linalg.norm(xy - np.asarray(self.p_WBase_xy, dtype=float), axis=1)

    def zones(self, xy: np.ndarray) -> list[str]:
        """Zone names of world positions (N, 2)."""
        d = self.distances(xy)
        return [ZONE_NAMES[int(z)] for z in classify_distances(d, S_a=self.S_a, S_b=self.S_b)]

    def allowed(
        self,
        true_xy: np.ndarray,
        seen_xy: np.ndarray,
        true_zone: str,
        seen_zone: str,
        band_m: float,
    ) -> bool:
        """Whether a person at ``true_xy`` (in ``true_zone``), seen at ``seen_xy`` in the
        neighbouring ``seen_zone``, is a confusion within ``band_m``: both distances from the
        base within ``band_m`` of the boundary between the two zones, and no farther apart than
        ``band_m`` (an error larger than the band is not forgiven, however near the truth)."""
        pair = {true_zone, seen_zone}
        if pair == {"red", "yellow"}:
            boundary = self.S_a
        elif pair == {"yellow", "green"}:
            boundary = self.S_b
        else:
            return False
        d_true, d_seen = self.distances(np.vstack([true_xy, seen_xy]))
        return (
            abs(d_true - boundary) <= band_m
            and abs(d_seen - boundary) <= band_m
            and abs(d_seen - d_true) <= band_m
        )


@dataclasses.dataclass
class FrameRecord:
    """What happened in one camera frame.

    Attributes:
        time: capture time, s.
        true_xy: (N, 2) true head (body axis) positions, world, m.
        true_zone: (N,) zone names of the true positions.
        in_view: (N,) bool, the operator's head is in view (see module docstring).
        true_uv: (N, 2) projected head centres, px.
        visible_fraction: (N,) visible share of each head disc.
        radius_px: (N,) projected head radius, px.
        detections: (K, 3) detector output [u, v, score].
        track_ids: (M,) reported track ids.
        track_xy: (M, 2) estimated head positions, world, m.
        track_zone: (M,) zone names of the estimates.
        track_predicted: (M,) bool, the track coasted through this frame.
        true_height: (N,) true head-top heights above the floor, m (None in recordings made
            before heights were recorded).
        track_height: (M,) estimated head-top heights, m (None likewise).
    """

    time: float
    true_xy: np.ndarray
    true_zone: list[str]
    in_view: np.ndarray
    true_uv: np.ndarray
    visible_fraction: np.ndarray
    radius_px: np.ndarray
    detections: np.ndarray
    track_ids: np.ndarray
    track_xy: np.ndarray
    track_zone: list[str]
    track_predicted: np.ndarray
    true_height: np.ndarray | None = None
    track_height: np.ndarray | None = None


def match_tracks(record: FrameRecord) -> list[tuple[int, int]]:
    """(operator index, track index) pairs: Hungarian on horizontal distance, gated."""
    n, m = len(record.true_xy), len(record.track_xy)
    if n == 0 or m == 0:
        return []
    cost = np.linalg.norm(record.true_xy[:, None, :] - record.track_xy[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(np.where(cost <= MATCH_RADIUS_M, cost, 1e6))
    return [
        (int(i), int(j)) for i, j in zip(rows, cols, strict=True) if cost[i, j] <= MATCH_RADIUS_M
    ]


def zone_pairs(
    record: FrameRecord, allowance: tuple[ZoneGeometry, float] | None = None
) -> list[tuple[str, str]]:
    """The (true zone, predicted zone) pairs of one frame (module docstring, rule 4); with
    ``allowance`` = (the zones' geometry, band in m), a person seen in the neighbouring zone
    within the band of their common boundary is counted in his true zone (the docstring's
    "position allowance")."""
    matches = match_tracks(record)
    track_of = dict(matches)
    matched_tracks = {j for _, j in matches}
    pairs = []
    for i in range(len(record.true_xy)):
        if record.in_view[i]:
            j = track_of.get(i)
            true, seen = record.true_zone[i], record.track_zone[j] if j is not None else NONE
            if allowance is not None and seen not in (true, NONE):
                geometry, band_m = allowance
                if geometry.allowed(record.true_xy[i], record.track_xy[j], true, seen, band_m):
                    seen = true
            pairs.append((true, seen))
    for j in range(len(record.track_xy)):
        if j not in matched_tracks:
            pairs.append((NONE, record.track_zone[j]))
    return pairs


def confusion_matrix(pairs: list[tuple[str, str]]) -> np.ndarray:
    """4 x 4 counts, rows = true (green, yellow, red, none), columns = predicted."""
    index = {label: k for k, label in enumerate(LABELS)}
    matrix = np.zeros((len(LABELS), len(LABELS)), dtype=int)
    for true, predicted in pairs:
        matrix[index[true], index[predicted]] += 1
    return matrix


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0 else float("nan")


def per_zone_metrics(matrix: np.ndarray) -> dict[str, dict[str, float]]:
    """Accuracy, precision, recall, F1 per zone (one-vs-rest) from a confusion matrix."""
    total = matrix.sum()
    result = {}
    for k, zone in enumerate(ZONES):
        tp = matrix[k, k]
        fn = matrix[k, :].sum() - tp
        fp = matrix[:, k].sum() - tp
        tn = total - tp - fn - fp
        precision, recall = _ratio(tp, tp + fp), _ratio(tp, tp + fn)
        f1 = _ratio(2 * precision * recall, precision + recall) if tp > 0 else 0.0
        result[zone] = {
            "accuracy": _ratio(tp + tn, total),
            "precision": precision,
            "recall": recall,
            "f1": f1,
            "support": int(tp + fn),
        }
    return result


def detection_metrics(records: list[FrameRecord]) -> dict[str, float]:
    """Detector precision and recall against in-view heads, pooled over the frames.

    Per frame, :func:`barrierless.verification.detection_metrics.match_detections` with the
    in-view heads as the positives: a detection within max(8 px, radius_px / 2) of an in-view
    head's projected centre is a true positive (one per head, by decreasing score); one within
    radius_px + 8 px of a partly visible head (0 < visible share, not in view) is ignored; any
    other detection is a false positive; an in-view head without a detection is a false
    negative.
    """
    tp = fp = fn = 0
    for r in records:
        heads = np.column_stack(
            [
                np.asarray(r.true_uv, dtype=float).reshape(-1, 2),
                np.asarray(r.radius_px, dtype=float).reshape(-1),
                np.asarray(r.visible_fraction, dtype=float).reshape(-1),
            ]
        )
        match = match_detections(r.detections, heads, positive=r.in_view)
        tp, fp, fn = tp + match.tp, fp + match.fp, fn + match.fn
    return {
        "precision": _ratio(tp, tp + fp),
        "recall": _ratio(tp, tp + fn),
        "true_positives": tp,
        "false_positives": fp,
        "false_negatives": fn,
    }


def person_under(record: FrameRecord, j: int) -> int | None:
    """The operator whose head lies within MATCH_RADIUS_M of track ``j`` (the nearest), None if
    nobody's does: under a ghost, the person it is a second track on."""
    gaps = np.linalg.norm(np.asarray(record.true_xy).reshape(-1, 2) - record.track_xy[j], axis=1)
    if len(gaps) == 0 or gaps.min() > MATCH_RADIUS_M:
        return None
    return int(np.argmin(gaps))


def ghost_causes(records: list[FrameRecord], geometry: ZoneGeometry | None = None) -> dict:
    """The ghost pairs (rule 4: a reported track matched to nobody) split by what lies under
    them: ``on_a_person`` when some operator's head (in view or not) is within MATCH_RADIUS_M
    of the track, so that the track is a second one on him (he is matched to another track or,
    out of view, to none): something he carries or holds, or a hand; ``elsewhere`` otherwise.
    With the zones' ``geometry``, ``on_a_person_nearer_the_robot`` counts the pairs on a person
    whose track is nearer the robot base than the nearest such head (a carried box held out
    toward the robot is nearer than its carrier: it intrudes first). ``elsewhere_unseen``
    counts the pairs elsewhere whose track was not measured in that frame (coasting, or held
    where something was lost: the lost-track rule's cautious side).

    Returns:
        ``{"ghost_pairs", "on_a_person", "elsewhere", "elsewhere_unseen"}`` and, with geometry,
        ``"on_a_person_nearer_the_robot"`` (counts).
    """
    total = on_person = nearer = unseen = 0
    for r in records:
        matched = {j for _, j in match_tracks(r)}
        for j in range(len(r.track_xy)):
            if j in matched:
                continue
            total += 1
            i = person_under(r, j)
            if i is None:
                unseen += int(r.track_predicted[j])
                continue
            on_person += 1
            if geometry is not None:
                d_track, d_head = geometry.distances(np.vstack([r.track_xy[j], r.true_xy[i]]))
                nearer += int(d_track < d_head)
    out = {
        "ghost_pairs": total,
        "on_a_person": on_person,
        "elsewhere": total - on_person,
        "elsewhere_unseen": unseen,
    }
    if geometry is not None:
        out["on_a_person_nearer_the_robot"] = nearer
    return out


def ghost_line(ghosts: dict) -> str:
    """One sentence of :func:`ghost_causes`'s counts, for the reports."""
    line = (
        f"ghost pairs: {ghosts['ghost_pairs']}, of them {ghosts['on_a_person']} on a person (a "
        f"second track within {MATCH_RADIUS_M} m of his head: something carried or held"
    )
    if "on_a_person_nearer_the_robot" in ghosts:
        line += f"; {ghosts['on_a_person_nearer_the_robot']} nearer the robot than his head"
    line += f") and {ghosts['elsewhere']} elsewhere"
    if ghosts.get("elsewhere_unseen"):
        line += f" ({ghosts['elsewhere_unseen']} of them held or coasting, not seen in that frame)"
    return line


def position_errors(records: list[FrameRecord]) -> np.ndarray:
    """Horizontal errors (m) of the tracks matched to in-view operators, over all frames."""
    errors = []
    for r in records:
        for i, j in match_tracks(r):
            if r.in_view[i]:
                errors.append(float(np.linalg.norm(r.true_xy[i] - r.track_xy[j])))
    return np.asarray(errors)


def position_error_split(recordings: list[list[FrameRecord]]) -> dict[str, float]:
    """How much of the horizontal head error is a constant offset per person and how much
    varies from frame to frame.

    Per person (operator index within a recording), over the frames where a track is matched to
    him in view: the offset is the mean error vector, the spread the mean distance of each
    frame's error from it. Returns the mean, 95th percentile and max of the offsets' lengths,
    the mean spread (each over people), and the people counted.
    """
    offsets, spreads = [], []
    for records in recordings:
        vectors: dict[int, list[np.ndarray]] = {}
        for r in records:
            for i, j in match_tracks(r):
                if r.in_view[i]:
                    vectors.setdefault(int(i), []).append(r.track_xy[j] - r.true_xy[i])
        for errors in vectors.values():
            e = np.asarray(errors, dtype=float)
            offset = e.mean(axis=0)
            offsets.append(float(np.linalg.norm(offset)))
            spreads.append(float(np.linalg.norm(e - offset, axis=1).mean()))
    if not offsets:
        nan = float("nan")
        return {
            "offset_mean": nan,
            "offset_p95": nan,
            "offset_max": nan,
            "spread_mean": nan,
            "people": 0,
        }
    return {
        "offset_mean": float(np.mean(offsets)),
        "offset_p95": float(np.percentile(offsets, 95)),
        "offset_max": float(np.max(offsets)),
        "spread_mean": float(np.mean(spreads)),
        "people": len(offsets),
    }


def tracking_metrics(records: list[FrameRecord]) -> dict[str, float]:
    """MOTA, IDF1 and identity switches (motmetrics) over in-view operators and all tracks,
    horizontal distance in metres, matches beyond MATCH_RADIUS_M not allowed."""
    return tracking_metrics_many([records])


def tracking_metrics_many(recordings: list[list[FrameRecord]]) -> dict[str, float]:
    """:func:`tracking_metrics` over several recordings at once: one motmetrics accumulator
    per recording (identities are a recording's own), the overall figures pooled over all."""
    import motmetrics  # deferred: it imports pandas (about a second)

    accumulators = []
    for records in recordings:
        accumulator = motmetrics.MOTAccumulator(auto_id=True)
        for r in records:
            objects = [i for i in range(len(r.true_xy)) if r.in_view[i]]
            # Tracks following an operator who is out of view are neither hits nor false alarms.
            out_of_view = {j for i, j in match_tracks(r) if not r.in_view[i]}
            kept = [j for j in range(len(r.track_ids)) if j not in out_of_view]
            hypotheses = [int(r.track_ids[j]) for j in kept]
            distances = motmetrics.distances.norm2squared_matrix(
                r.true_xy[objects].reshape(-1, 2),
                r.track_xy[kept].reshape(-1, 2),
                max_d2=MATCH_RADIUS_M**2,
            )
            accumulator.update(objects, hypotheses, np.sqrt(distances))
        accumulators.append(accumulator)
    handler = motmetrics.metrics.create()
    names = [f"recording_{k}" for k in range(len(accumulators))]
    summary = handler.compute_many(
        accumulators,
        metrics=["mota", "idf1", "num_switches", "num_frames"],
        names=names,
        generate_overall=len(accumulators) > 1,
    )
    row = summary.loc["OVERALL"] if len(accumulators) > 1 else summary.iloc[0]
    return {
        "mota": float(row["mota"]),
        "idf1": float(row["idf1"]),
        "id_switches": int(row["num_switches"]),
        "frames": int(row["num_frames"]),
    }


def lower_confidence_bound(successes: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson lower bound on a proportion: the true rate is at least this
    with the given confidence (nan without trials)."""
    if trials <= 0:
        return float("nan")
    if successes <= 0:
        return 0.0
    return float(beta.ppf(1.0 - confidence, successes, trials - successes + 1))


def zone_confidence_bounds(matrix: np.ndarray, confidence: float = 0.95) -> dict:
    """Per zone, the Clopper-Pearson lower bounds of precision and recall from a confusion
    matrix (:func:`confusion_matrix`), treating pairs as independent trials. (Successive frames
    are not independent, so read the bounds as optimistic.)"""
    bounds = {}
    for k, zone in enumerate(ZONES):
        tp = int(matrix[k, k])
        bounds[zone] = {
            "precision": lower_confidence_bound(tp, int(matrix[:, k].sum()), confidence),
            "recall": lower_confidence_bound(tp, int(matrix[k, :].sum()), confidence),
        }
    return bounds


def clustered_lower_bound(
    successes: np.ndarray, trials: np.ndarray, confidence: float = 0.95
) -> float:
    """One-sided lower bound on a pooled proportion whose trials come in clusters (recordings)
    that are independent of one another but not within: Korn and Graubard's (1998)
    Clopper-Pearson bound at the effective sample size.

    The pooled rate p = sum(a) / sum(n) over clusters i with a_i successes of n_i trials; its
    variance from the spread between clusters (the ratio estimator's, with replacement),
    v = m / (m - 1) sum (a_i - p n_i)^2 / N^2; the effective sample size n_eff = p (1 - p) / v
    (the number of independent trials that would give that variance), scaled by
    (t_{N-1} / t_{m-1})^2 for having only m clusters to estimate v from, at most N. The bound is
    the Clopper-Pearson one of p n_eff successes in n_eff trials. When v = 0 (every cluster at
    the same rate, all of them perfect included) nothing says the frames are correlated and the
    bound is the pooled Clopper-Pearson one.

    Args:
        successes: (m,) successes per cluster.
        trials: (m,) trials per cluster (clusters without trials are left out).
        confidence: the one-sided confidence.

    Returns:
        The lower bound; nan without trials or with fewer than two clusters with trials (no
        spread to estimate).
    """
    a = np.asarray(successes, dtype=float).ravel()
    n = np.asarray(trials, dtype=float).ravel()
    if a.shape != n.shape or np.any(a < 0) or np.any(a > n):
        raise ValueError(f"need 0 <= successes <= trials per cluster; got {a!r} of {n!r}")
    a, n = a[n > 0], n[n > 0]
    m, total = len(n), float(n.sum())
    if m < 2:
        return float("nan")
    p = a.sum() / total
    v = m / (m - 1) * float(np.sum((a - p * n) ** 2)) / total**2
    alpha = 1.0 - confidence
    scale = (student_t.ppf(confidence, total - 1) / student_t.ppf(confidence, m - 1)) ** 2
    n_eff = total if v <= 0 else min(total, p * (1 - p) / v * scale)
    x = p * n_eff
    if x <= 0:
        return 0.0
    return float(beta.ppf(alpha, x, n_eff - x + 1))


def zone_clustered_bounds(matrices: list[np.ndarray], confidence: float = 0.95) -> dict:
    """Per zone, :func:`clustered_lower_bound` of precision and recall with each confusion
    matrix (one per recording) a cluster: what the pooled bounds of
    :func:`zone_confidence_bounds` become when a recording's frames are not taken as
    independent of one another."""
    stack = np.asarray(matrices, dtype=float)
    bounds = {}
    for k, zone in enumerate(ZONES):
        tp = stack[:, k, k]
        bounds[zone] = {
            "precision": clustered_lower_bound(tp, stack[:, :, k].sum(axis=1), confidence),
            "recall": clustered_lower_bound(tp, stack[:, k, :].sum(axis=1), confidence),
        }
    return bounds


# Shapes of the array fields of a FrameRecord (-1: any length), for record_from_json.
_ARRAY_FIELDS = {
    "true_xy": ((-1, 2), float),
    "in_view": ((-1,), bool),
    "true_uv": ((-1, 2), float),
    "visible_fraction": ((-1,), float),
    "radius_px": ((-1,), float),
    "detections": ((-1, 3), float),
    "track_ids": ((-1,), int),
    "track_xy": ((-1, 2), float),
    "track_predicted": ((-1,), bool),
    "true_height": ((-1,), float),
    "track_height": ((-1,), float),
}
# Fields that recordings made by earlier versions lack (read as None).
_OPTIONAL_FIELDS = ("true_height", "track_height")


def record_to_json(record: FrameRecord) -> dict:
    """A FrameRecord as plain JSON values (arrays as nested lists)."""
    out = {}
    for field in dataclasses.fields(FrameRecord):
        value = getattr(record, field.name)
        if value is not None and field.name in _ARRAY_FIELDS:
            value = np.asarray(value).tolist()
        out[field.name] = value
    return out


def record_from_json(data: dict) -> FrameRecord:
    """The inverse of :func:`record_to_json`.

    Raises:
        KeyError, ValueError: a field is missing or has the wrong shape.
    """
    values = {}
    for field in dataclasses.fields(FrameRecord):
        value = data.get(field.name) if field.name in _OPTIONAL_FIELDS else data[field.name]
        if value is None and field.name in _OPTIONAL_FIELDS:
            pass
        elif field.name in _ARRAY_FIELDS:
            shape, dtype = _ARRAY_FIELDS[field.name]
            value = np.asarray(value, dtype=dtype).reshape(shape)
        elif field.name == "time":
            value = float(value)
        else:
            value = [str(z) for z in value]
        values[field.name] = value
    return FrameRecord(**values)
