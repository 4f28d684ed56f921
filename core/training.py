"""Training of the CNN head detector (the logic of ``barrierless train-detector``).

Data: :func:`barrierless.diagrams.scenes.generate_frames` renders randomized overhead depth
frames; the training set uses seed ``seed * 1000 + 1`` and the validation set seed
``seed * 1000 + 2`` (:func:`data_seeds`). Evaluations of the shipped weights must use other
seeds (the shipped weights use ``seed = 0``: data seeds 1 and 2).

Detection metrics (:func:`match_detections`), per frame, at a score threshold:

* A **positive** is a labelled head with ``visible_fraction >= 0.3`` whose centre pixel lies
  inside the image (``0 <= u <= W - 1`` and ``0 <= v <= H - 1``).
* A **don't-care** head is any other head with ``visible_fraction > 0`` (barely visible, or
  centred outside the image): a detection within ``radius_px + 8`` px of its centre is neither
  a true nor a false positive, and missing it is not a miss.
* Detections are taken by decreasing score; each is matched to the nearest unmatched
  positive within ``max(8 px, 0.5 * radius_px)`` of its centre (a **true positive**),
  otherwise ignored if near a don't-care head, otherwise it is a **false positive**.
  Unmatched positives are **false negatives**.
* precision = TP / (TP + FP), recall = TP / (TP + FN), F1 their harmonic mean (1 when the
  denominator is 0), summed over all frames of the set.

Loss: CenterNet's penalty-reduced focal loss (alpha 2, beta 4) on the heatmap, against
Gaussian bumps (sigma = radius / 3, in cells) peaked at each positive's cell, with the
don't-care heads' cells masked out; plus an L1 loss of the sub-cell offsets at the peaks.
Both are normalized by the number of positives in the batch.

Augmentation (drawn from the run's torch.Generator): a rot90 of the whole batch with
probability 1/2, per-frame horizontal and vertical flips (each 1/2), and a per-frame offset of
the heights uniform in +-5 cm (an error of the per-frame floor estimate, as if the camera were
up to 5 cm higher or lower); labels are transformed with the frames.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time

import numpy as np
import torch
import torch.nn.functional as F

from barrierless.systems.head_detector import (
    WEIGHTS_FORMAT,
    HeadNet,
    Preprocessing,
    decode_heatmap,
    preprocess_depth,
)

MIN_VISIBLE_FRACTION = 0.3
"""Heads at least this visible (and centred in the image) are positives of the metrics."""
STRICT_VISIBLE_FRACTION = 0.5
"""The positives' visible fraction of the second set of metrics (that of verification)."""
MATCH_MIN_PX = 8.0
"""Smallest match tolerance, full-resolution pixels."""
MATCH_RADIUS_FRACTION = 0.5
"""Match tolerance as a fraction of the head's image radius (the larger tolerance applies)."""
EVAL_SCORE_THRESHOLD = 0.5
"""Score threshold of the per-epoch metrics (DetectorConfig's default)."""
REPORT_THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7)
"""Thresholds of the final precision/recall table."""
DEPTH_OFFSET_M = 0.05
"""Half-range of the height-offset augmentation (an error of the floor estimate), metres."""


def data_seeds(seed: int) -> dict[str, int]:
    """The ``generate_frames`` seeds of a training run: train ``seed * 1000 + 1``, val
    ``seed * 1000 + 2``."""
    return {"train": seed * 1000 + 1, "val": seed * 1000 + 2}


@dataclasses.dataclass
class PreparedFrames:
    """Frames turned into net inputs, with their labels.

    Attributes:
        inputs: (N, 2, h, w) float16 preprocessed frames.
        heads: Per frame, (K_i, 4) float64 ``u, v, radius_px, visible_fraction``.
        image_shape: (H, W) of the full-resolution frames.
    """

    inputs: torch.Tensor
    heads: list[np.ndarray]
    image_shape: tuple[int, int]

    def __len__(self) -> int:
        return len(self.heads)


def prepare_frames(
    depth_mm: np.ndarray, heads: list[np.ndarray], *, preprocessing: Preprocessing
) -> PreparedFrames:
    """Preprocesses (N, H, W) uint16 frames in chunks into float16 net inputs.

    Args:
        depth_mm: (N, H, W) uint16 millimetres.
        heads: Per frame, (K_i, 4) ``u, v, radius_px, visible_fraction``.
        preprocessing: The input transform.

    Returns:
        The prepared frames.
    """
    if len(heads) != len(depth_mm):
        raise ValueError(f"{len(heads)} head arrays for {len(depth_mm)} frames")
    chunks = [
        preprocess_depth(depth_mm[i : i + 256], preprocessing=preprocessing).to(torch.float16)
        for i in range(0, len(depth_mm), 256)
    ]
    d = preprocessing.downsample
    inputs = (
        torch.cat(chunks)
        if chunks
        else torch.zeros(
            (0, 2, depth_mm.shape[1] // d, depth_mm.shape[2] // d), dtype=torch.float16
        )
    )
    return PreparedFrames(
        inputs=inputs,
        heads=[np.asarray(h, dtype=np.float64).reshape(-1, 4) for h in heads],
        image_shape=(int(depth_mm.shape[1]), int(depth_mm.shape[2])),
    )


def load_or_generate(
    *, num_frames: int, seed: int, data_cache: pathlib.Path | None, progress: bool
) -> tuple[np.ndarray, list[np.ndarray]]:
    """``generate_frames(num_frames=num_frames, seed=seed)``: its depth frames and heads, read
    from / written to the folder ``data_cache`` (uncompressed .npz) when given.

    Frame i of ``generate_frames`` depends on (seed, i) only, so the first frames of a cached
    larger set of the same seed serve as well.
    """
    cache_file = None
    if data_cache is not None:
        cache_file = pathlib.Path(data_cache) / f"head_frames_seed{seed}_n{num_frames}.npz"
        cached = sorted(
            (int(f.stem.rpartition("_n")[2]), f)
            for f in pathlib.Path(data_cache).glob(f"head_frames_seed{seed}_n*.npz")
            if f.stem.rpartition("_n")[2].isdigit()
        )
        for n, f in cached:
            if n >= num_frames:
                with np.load(f) as data:
                    counts = data["counts"]
                    heads = np.split(data["heads"], np.cumsum(counts)[:-1]) if len(counts) else []
                    return data["depth_mm"][:num_frames], [
                        h.reshape(-1, 4) for h in heads[:num_frames]
                    ]
    from barrierless.diagrams.scenes import generate_frames

    frames = generate_frames(num_frames=num_frames, seed=seed, progress=progress)
    depth_mm, heads = frames.depth_mm, [np.asarray(h, float).reshape(-1, 4) for h in frames.heads]
    if cache_file is not None:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache_file.with_name(cache_file.stem + ".partial.npz")
        np.savez(
            tmp,
            depth_mm=depth_mm,
            heads=np.concatenate([np.zeros((0, 4))] + heads),
            counts=np.array([len(h) for h in heads], dtype=np.int64),
        )
        tmp.replace(cache_file)
    return depth_mm, heads


def _positive_mask(
    heads: np.ndarray,
    image_shape: tuple[int, int],
    min_visible_fraction: float = MIN_VISIBLE_FRACTION,
) -> np.ndarray:
    h, w = image_shape
    u, v, vis = heads[:, 0], heads[:, 1], heads[:, 3]
    return (vis >= min_visible_fraction) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)


@dataclasses.dataclass
class MatchResult:
    """Counts of one frame (or a sum of frames); see the module docstring."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    errors_px: list[float] = dataclasses.field(default_factory=list)

    def __iadd__(self, other: MatchResult) -> MatchResult:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        self.errors_px.extend(other.errors_px)
        return self

    def as_dict(self) -> dict:
        """precision, recall, f1, counts, mean and max centre error of the true positives."""
        precision = self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0
        recall = self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        errors = np.asarray(self.errors_px)
        return {
            "precision": precision,
            "recall": recall,
            "f1": f1,
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "mean_error_px": float(errors.mean()) if errors.size else float("nan"),
            "max_error_px": float(errors.max()) if errors.size else float("nan"),
        }


def match_detections(
    detections: np.ndarray,
    heads: np.ndarray,
    *,
    image_shape: tuple[int, int],
    min_visible_fraction: float = MIN_VISIBLE_FRACTION,
) -> MatchResult:
    """Matches one frame's detections to its labelled heads (see the module docstring).

    Args:
        detections: (K, 3) ``u, v, score``.
        heads: (M, 4) ``u, v, radius_px, visible_fraction``.
        image_shape: (H, W) of the frame.
        min_visible_fraction: Visible fraction of a positive.

    Returns:
        TP, FP, FN and the centre errors of the true positives, pixels.
    """
    detections = np.asarray(detections, dtype=float).reshape(-1, 3)
    heads = np.asarray(heads, dtype=float).reshape(-1, 4)
    positive = _positive_mask(heads, image_shape, min_visible_fraction)
    dont_care = ~positive & (heads[:, 3] > 0)
    tolerance = np.maximum(MATCH_MIN_PX, MATCH_RADIUS_FRACTION * heads[:, 2])
    matched = np.zeros(len(heads), dtype=bool)
    result = MatchResult()
    for det in detections[np.argsort(-detections[:, 2], kind="stable")]:
        distance = np.hypot(heads[:, 0] - det[0], heads[:, 1] - det[1])
        candidates = positive & ~matched & (distance <= tolerance)
        if candidates.any():
            k = int(np.argmin(np.where(candidates, distance, np.inf)))
            matched[k] = True
            result.tp += 1
            result.errors_px.append(float(distance[k]))
        elif not (dont_care & (distance <= heads[:, 2] + MATCH_MIN_PX)).any():
            result.fp += 1
    result.fn = int((positive & ~matched).sum())
    return result


def make_targets(
    heads: list[np.ndarray],
    *,
    image_shape: tuple[int, int],
    grid_shape: tuple[int, int],
    stride: int,
) -> tuple[torch.Tensor, ...]:
    """Training targets of a batch at the heatmap resolution.

    Args:
        heads: Per frame, (K_i, 4) ``u, v, radius_px, visible_fraction``.
        image_shape: (H, W) full-resolution size.
        grid_shape: (h, w) heatmap size.
        stride: Full-resolution pixels per cell.

    Returns:
        heat (N, h, w) Gaussian bumps, peaks (N, h, w) 1 at positives' cells, weight (N, h, w)
        0 on don't-care heads, offsets (N, 2, h, w) at the peaks; float32.
    """
    n = len(heads)
    gh, gw = grid_shape
    heat = np.zeros((n, gh, gw), np.float32)
    peaks = np.zeros((n, gh, gw), np.float32)
    weight = np.ones((n, gh, gw), np.float32)
    offsets = np.zeros((n, 2, gh, gw), np.float32)
    rows, cols = np.mgrid[0:gh, 0:gw].astype(np.float32)
    for b, frame_heads in enumerate(heads):
        if len(frame_heads) == 0:
            continue
        positive = _positive_mask(frame_heads, image_shape)
        for (u, v, radius, vis), is_positive in zip(frame_heads, positive, strict=True):
            cu, cv, r = u / stride, v / stride, radius / stride
            if is_positive:
                j = min(int(math.floor(cu)), gw - 1)
                i = min(int(math.floor(cv)), gh - 1)
                sigma = max(r / 3.0, 0.4)
                bump = np.exp(-((cols - j) ** 2 + (rows - i) ** 2) / (2 * sigma**2))
                np.maximum(heat[b], bump, out=heat[b])
                peaks[b, i, j] = 1.0
                offsets[b, :, i, j] = (cu - j, cv - i)
            elif vis > 0:
                near = np.hypot(cols + 0.5 - cu, rows + 0.5 - cv) <= r + 0.5
                weight[b][near] = 0.0
        weight[b][peaks[b] > 0] = 1.0
    return tuple(torch.from_numpy(a) for a in (heat, peaks, weight, offsets))


def detection_loss(
    out: torch.Tensor,
    heat: torch.Tensor,
    peaks: torch.Tensor,
    weight: torch.Tensor,
    offsets: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Focal heatmap loss and L1 offset loss of raw net outputs (N, 3, h, w)."""
    logits = out[:, 0]
    num_pos = peaks.sum().clamp(min=1.0)
    p = torch.sigmoid(logits)
    pos = F.logsigmoid(logits) * (1 - p) ** 2 * peaks
    neg = F.logsigmoid(-logits) * p**2 * (1 - heat) ** 4 * (1 - peaks)
    focal = -((pos + neg) * weight).sum() / num_pos
    l1 = ((out[:, 1:3] - offsets).abs() * peaks[:, None]).sum() / num_pos
    return focal, l1


def augment(
    inputs: torch.Tensor,
    heads: list[np.ndarray],
    *,
    image_shape: tuple[int, int],
    preprocessing: Preprocessing,
    generator: torch.Generator,
) -> tuple[torch.Tensor, list[np.ndarray], tuple[int, int]]:
    """Random rot90 (whole batch), flips and depth offsets (per frame); see the module docstring.

    Returns:
        The augmented inputs, heads (transformed copies) and full-resolution image shape.
    """
    n = len(heads)
    heads = [h.copy() for h in heads]
    height, width = image_shape
    x = inputs.to(torch.float32)
    if torch.rand((), generator=generator) < 0.5:
        # torch.rot90 (counter-clockwise): pixel (row v, column u) -> (row W - 1 - u, column v).
        x = torch.rot90(x, 1, dims=(2, 3))
        for h in heads:
            h[:, 0], h[:, 1] = h[:, 1].copy(), width - 1 - h[:, 0]
        height, width = width, height
    flip_u = torch.rand(n, generator=generator) < 0.5
    flip_v = torch.rand(n, generator=generator) < 0.5
    x = torch.where(flip_u[:, None, None, None], x.flip(3), x)
    x = torch.where(flip_v[:, None, None, None], x.flip(2), x)
    for b, h in enumerate(heads):
        if flip_u[b]:
            h[:, 0] = width - 1 - h[:, 0]
        if flip_v[b]:
            h[:, 1] = height - 1 - h[:, 1]
    offset_m = (torch.rand(n, generator=generator) * 2 - 1) * DEPTH_OFFSET_M
    shift = (offset_m / preprocessing.height_scale_m)[:, None, None]
    x[:, 0] = x[:, 0] - shift * (x[:, 1] > 0)
    return x, heads, (height, width)


def evaluate(
    net: HeadNet,
    data: PreparedFrames,
    *,
    preprocessing: Preprocessing,
    thresholds: tuple[float, ...] = (EVAL_SCORE_THRESHOLD,),
    batch_size: int = 64,
) -> tuple[float, dict[float, dict]]:
    """Validation loss and detection metrics (per score threshold) of ``net`` on ``data``;
    at EVAL_SCORE_THRESHOLD also with positives at least STRICT_VISIBLE_FRACTION visible
    (entry ``visible_0.5``)."""
    net.eval()
    totals = {t: MatchResult() for t in thresholds}
    strict = MatchResult()
    loss_sum, weight_sum = 0.0, 0.0
    with torch.inference_mode():
        for start in range(0, len(data), batch_size):
            x = data.inputs[start : start + batch_size].to(torch.float32)
            heads = data.heads[start : start + batch_size]
            out = net(x)
            targets = make_targets(
                heads,
                image_shape=data.image_shape,
                grid_shape=tuple(out.shape[-2:]),
                stride=preprocessing.downsample * net.net_stride,
            )
            focal, l1 = detection_loss(out, *targets)
            num_pos = float(targets[1].sum().clamp(min=1.0))
            loss_sum += float(focal + l1) * num_pos
            weight_sum += num_pos
            heat = torch.sigmoid(out[:, 0])
            for b, frame_heads in enumerate(heads):
                for t in thresholds:
                    detections = decode_heatmap(
                        heat[b],
                        out[b, 1:3],
                        stride=preprocessing.downsample * net.net_stride,
                        score_threshold=t,
                    )
                    totals[t] += match_detections(
                        detections, frame_heads, image_shape=data.image_shape
                    )
                    if t == EVAL_SCORE_THRESHOLD:
                        strict += match_detections(
                            detections,
                            frame_heads,
                            image_shape=data.image_shape,
                            min_visible_fraction=STRICT_VISIBLE_FRACTION,
                        )
    metrics = {t: m.as_dict() for t, m in totals.items()}
    if EVAL_SCORE_THRESHOLD in metrics:
        metrics[EVAL_SCORE_THRESHOLD]["visible_0.5"] = strict.as_dict()
    return loss_sum / max(weight_sum, 1.0), metrics


def _save_checkpoint(path: pathlib.Path, **state) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    torch.save(state, tmp)
    tmp.replace(path)


def _plot_learning_curves(history: list[dict], path: pathlib.Path) -> None:
    # A Figure with its own Agg canvas: no global matplotlib backend is selected.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(fig)
    epochs = [h["epoch"] for h in history]
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(epochs, [h["train_loss"] for h in history], "o-", label="train loss")
    ax.plot(epochs, [h["val_loss"] for h in history], "s-", label="val loss")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("focal + L1 offset loss")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax = fig.add_subplot(1, 2, 2)
    for key in ("precision", "recall", "f1"):
        ax.plot(epochs, [h[key] for h in history], "o-", label=f"val {key}")
    ax.set_xlabel("epoch")
    ax.set_ylabel(f"at score >= {EVAL_SCORE_THRESHOLD}")
    ax.set_ylim(min(0.9, min(min(h["precision"], h["recall"]) for h in history) - 0.02), 1.005)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=120)


def train_detector(
    *,
    seed: int,
    num_train: int,
    num_val: int,
    epochs: int,
    out: pathlib.Path,
    report_dir: pathlib.Path,
    data_cache: pathlib.Path | None = None,
    progress: bool = True,
    batch_size: int = 32,
    learning_rate: float = 3e-3,
    widths: tuple[int, int, int] = (16, 32, 64),
    net_stride: int = 2,
    preprocessing: Preprocessing | None = None,
    num_threads: int | None = None,
    checkpoint: pathlib.Path | None = None,
) -> dict:
    """Generates data, trains a :class:`HeadNet`, writes its weights and a report.

    The run is reproducible for a given seed, data, torch version and thread count: the
    weights' initialization, the batch order and the augmentation all come from ``seed``
    (torch's global RNG is forked and restored; deterministic algorithms are switched on for
    the run and restored), batches are drawn in this process (``num_workers=0``).

    Args:
        seed: Seed of the run; the data seeds are :func:`data_seeds` (``seed * 1000 + 1`` for
            training, ``+ 2`` for validation).
        num_train: Training frames.
        num_val: Validation frames.
        epochs: Passes over the training frames.
        out: The weights file to write (``.pt``).
        report_dir: Folder for ``learning_curves.png`` and ``training_metrics.json``.
        data_cache: Folder to keep the prepared frames in (and to reuse them from), or None.
        progress: Show progress bars and per-epoch lines.
        batch_size: Frames per optimizer step.
        learning_rate: Peak learning rate of the one-cycle Adam schedule.
        widths: HeadNet's stage widths.
        net_stride: HeadNet's output stride (4 or 2) relative to its input.
        preprocessing: The input transform (default: ``Preprocessing()``).
        num_threads: torch intra-op threads for the run (restored afterwards); None keeps
            torch's setting. On a shared machine 1 avoids the slow-down of more threads than
            free cores.
        checkpoint: A file to save the run's state to after every epoch and to resume from
            (it must come from the same arguments); the resumed run gives the same weights as
            an uninterrupted one. None: no checkpoints.

    Returns:
        The metrics also written to ``training_metrics.json``: the per-epoch history, the
        final validation metrics per score threshold and timings.

    Raises:
        ValueError: A count below 1, or a learning rate / batch size that is not > 0.
    """
    from tqdm.auto import tqdm

    for name, value in (
        ("num_train", num_train),
        ("num_val", num_val),
        ("epochs", epochs),
        ("batch_size", batch_size),
    ):
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{name}={value!r} must be an int >= 1")
    if not (math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate={learning_rate!r} must be > 0")
    out = pathlib.Path(out)
    report_dir = pathlib.Path(report_dir)
    seeds = data_seeds(seed)
    preprocessing = Preprocessing() if preprocessing is None else preprocessing
    log = tqdm.write if progress else (lambda *_: None)

    t0 = time.perf_counter()
    prepared = {}
    for name, num_frames in (("train", num_train), ("val", num_val)):
        depth_mm, heads = load_or_generate(
            num_frames=num_frames, seed=seeds[name], data_cache=data_cache, progress=progress
        )
        prepared[name] = prepare_frames(depth_mm, heads, preprocessing=preprocessing)
        del depth_mm
    train, val = prepared["train"], prepared["val"]
    data_seconds = time.perf_counter() - t0
    num_heads = {
        name: int(sum(_positive_mask(h, d.image_shape).sum() for h in d.heads))
        for name, d in (("train", train), ("val", val))
    }
    log(
        f"data: {len(train)} train frames (seed {seeds['train']}, {num_heads['train']} positive "
        f"heads), {len(val)} val frames (seed {seeds['val']}, {num_heads['val']} positive heads), "
        f"{data_seconds:.1f} s"
    )

    deterministic = torch.are_deterministic_algorithms_enabled()
    threads = torch.get_num_threads()
    history: list[dict] = []
    t1 = time.perf_counter()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        torch.use_deterministic_algorithms(True)
        if num_threads is not None:
            torch.set_num_threads(num_threads)
        try:
            net = HeadNet(widths=widths, net_stride=net_stride)
            generator = torch.Generator().manual_seed(seed)
            loader = torch.utils.data.DataLoader(
                range(len(train)),
                batch_size=batch_size,
                shuffle=True,
                generator=generator,
                num_workers=0,
            )
            optimizer = torch.optim.Adam(net.parameters(), lr=learning_rate)
            scheduler = torch.optim.lr_scheduler.OneCycleLR(
                optimizer,
                max_lr=learning_rate,
                total_steps=epochs * len(loader),
                pct_start=min(0.3, 1.0 / epochs + 0.05),
            )
            run_key = {
                "seed": seed,
                "data_seeds": seeds,
                "num_train": num_train,
                "num_val": num_val,
                "epochs": epochs,
                "batch_size": batch_size,
                "learning_rate": learning_rate,
                "architecture": net.architecture(),
                "preprocessing": dataclasses.asdict(preprocessing),
            }
            first_epoch = 1
            if checkpoint is not None and pathlib.Path(checkpoint).is_file():
                state = torch.load(checkpoint, weights_only=True)
                if state["run"] != json.loads(json.dumps(run_key)):
                    raise ValueError(
                        f"checkpoint={str(checkpoint)!r} belongs to another run: {state['run']!r}"
                    )
                net.load_state_dict(state["net"])
                optimizer.load_state_dict(state["optimizer"])
                scheduler.load_state_dict(state["scheduler"])
                generator.set_state(state["generator"])
                history = list(state["history"])
                first_epoch = len(history) + 1
                log(f"resuming from {checkpoint} after epoch {len(history)}")
            bar = tqdm(
                total=epochs * len(loader),
                initial=(first_epoch - 1) * len(loader),
                desc="train-detector",
                disable=not progress,
            )
            for epoch in range(first_epoch, epochs + 1):
                net.train()
                t_epoch = time.perf_counter()
                loss_sum, steps = 0.0, 0
                for index in loader:
                    index = index.tolist()
                    x, heads, image_shape = augment(
                        train.inputs[index],
                        [train.heads[i] for i in index],
                        image_shape=train.image_shape,
                        preprocessing=preprocessing,
                        generator=generator,
                    )
                    y = net(x)
                    targets = make_targets(
                        heads,
                        image_shape=image_shape,
                        grid_shape=tuple(y.shape[-2:]),
                        stride=preprocessing.downsample * net.net_stride,
                    )
                    focal, l1 = detection_loss(y, *targets)
                    loss = focal + l1
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    scheduler.step()
                    loss_sum += loss.item()
                    steps += 1
                    bar.update(1)
                    bar.set_postfix(epoch=epoch, loss=f"{loss.item():.3f}")
                val_loss, val_metrics = evaluate(net, val, preprocessing=preprocessing)
                m = val_metrics[EVAL_SCORE_THRESHOLD]
                row = {
                    "epoch": epoch,
                    "train_loss": loss_sum / max(steps, 1),
                    "val_loss": val_loss,
                    **m,
                    "seconds": time.perf_counter() - t_epoch,
                }
                history.append(row)
                log(
                    f"epoch {epoch:3d}  train loss {row['train_loss']:.4f}  val loss "
                    f"{val_loss:.4f}  P {m['precision']:.4f}  R {m['recall']:.4f}  "
                    f"F1 {m['f1']:.4f}  (TP {m['tp']} FP {m['fp']} FN {m['fn']}, "
                    f"err {m['mean_error_px']:.2f} px; vis >= {STRICT_VISIBLE_FRACTION}: P "
                    f"{m['visible_0.5']['precision']:.4f} R {m['visible_0.5']['recall']:.4f})  "
                    f"{row['seconds']:.0f} s"
                )
                if checkpoint is not None:
                    _save_checkpoint(
                        pathlib.Path(checkpoint),
                        run=run_key,
                        net=net.state_dict(),
                        optimizer=optimizer.state_dict(),
                        scheduler=scheduler.state_dict(),
                        generator=generator.get_state(),
                        history=json.loads(json.dumps(history)),
                    )
            bar.close()
            _, final = evaluate(net, val, preprocessing=preprocessing, thresholds=REPORT_THRESHOLDS)
            run_threads = torch.get_num_threads()
        finally:
            torch.use_deterministic_algorithms(deterministic)
            torch.set_num_threads(threads)
    train_seconds = time.perf_counter() - t1

    metrics = {
        "seed": seed,
        "data_seeds": seeds,
        "num_train": num_train,
        "num_val": num_val,
        "positive_heads": num_heads,
        "epochs": epochs,
        "batch_size": batch_size,
        "learning_rate": learning_rate,
        "score_threshold": EVAL_SCORE_THRESHOLD,
        "history": history,
        "final": history[-1],
        "val_by_threshold": {f"{t:g}": final[t] for t in REPORT_THRESHOLDS},
        "data_seconds": data_seconds,
        "train_seconds": train_seconds,
        "torch_version": torch.__version__,
        "num_threads": run_threads,
        "definition": (
            f"positives: heads with visible_fraction >= {MIN_VISIBLE_FRACTION} centred in the "
            f"image; a detection matches the nearest unmatched positive within max("
            f"{MATCH_MIN_PX} px, {MATCH_RADIUS_FRACTION} * radius_px); detections within "
            f"radius_px + {MATCH_MIN_PX} px of other partly visible heads are ignored"
        ),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": WEIGHTS_FORMAT,
            "state_dict": net.state_dict(),
            "architecture": net.architecture(),
            "preprocessing": dataclasses.asdict(preprocessing),
            "training": json.loads(json.dumps(metrics)),
        },
        out,
    )
    report_dir.mkdir(parents=True, exist_ok=True)
    (report_dir / "training_metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    _plot_learning_curves(history, report_dir / "learning_curves.png")
    log(f"wrote {out} ({out.stat().st_size / 1024:.0f} KiB) and {report_dir}")
    return metrics
