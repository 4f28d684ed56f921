"""Training of the CNN head detector (the logic of ``barrierless train-detector``).

Data, targets and augmentation: `barrierless.learning.dataset`. Detection metrics, per frame at
a score threshold: :func:`barrierless.verification.detection_metrics.match_detections`, with
positives the heads at least ``LABEL_VISIBLE_FRACTION`` (0.3) visible, and in the entry
``visible_0.5`` the in-view heads (``IN_VIEW_VISIBLE_FRACTION``, 0.5).

Loss: CenterNet's penalty-reduced focal loss (alpha 2, beta 4) on the heatmap, against
Gaussian bumps (sigma = radius / 3, in cells) peaked at each positive's cell, with the
don't-care heads' cells masked out; plus an L1 loss of the sub-cell offsets at the peaks.
Both are normalized by the number of positives in the batch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time

import torch.nn.functional as F
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from barrierless.learning.dataset import (
    LABEL_VISIBLE_FRACTION,
    NOISE_VARIETY,
    PreparedFrames,
    augment,
    data_seeds,
    load_or_generate,
    make_targets,
    prepare_frames,
)
from barrierless.scenario import ScenarioError
from barrierless.systems.head_detector import WEIGHTS_FORMAT, HeadNet, Preprocessing, decode_heatmap
from barrierless.torch_import import torch
from barrierless.verification.detection_metrics import (
    IN_VIEW_VISIBLE_FRACTION,
    MATCH_MIN_PX,
    MATCH_RADIUS_FRACTION,
    MatchResult,
    match_detections,
    positive_heads,
)

EVAL_SCORE_THRESHOLD = 0.5
"""Score threshold of the per-epoch metrics (DetectorConfig's default)."""
REPORT_THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7)
"""Thresholds of the final precision/recall table."""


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


def evaluate(
    net: HeadNet,
    data: PreparedFrames,
    *,
    preprocessing: Preprocessing,
    thresholds: tuple[float, ...] = (EVAL_SCORE_THRESHOLD,),
    batch_size: int = 64,
) -> tuple[float, dict[float, dict]]:
    """Validation loss and detection metrics (per score threshold) of ``net`` on ``data``;
    at EVAL_SCORE_THRESHOLD also with positives at least IN_VIEW_VISIBLE_FRACTION visible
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
                        detections,
                        frame_heads,
                        image_shape=data.image_shape,
                        min_visible_fraction=LABEL_VISIBLE_FRACTION,
                    )
                    if t == EVAL_SCORE_THRESHOLD:
                        strict += match_detections(
                            detections,
                            frame_heads,
                            image_shape=data.image_shape,
                            min_visible_fraction=IN_VIEW_VISIBLE_FRACTION,
                        )
    metrics = {t: m.as_dict() for t, m in totals.items()}
    if EVAL_SCORE_THRESHOLD in metrics:
        metrics[EVAL_SCORE_THRESHOLD]["visible_0.5"] = strict.as_dict()
    return loss_sum / max(weight_sum, 1.0), metrics


def load_checkpoint(path: pathlib.Path) -> dict:
    """A training checkpoint's state (``run``, ``net``, ``optimizer``, ...).

    Raises:
        ScenarioError: the file does not load, or holds no checkpoint (named).
    """
    try:
        state = torch.load(path, weights_only=True)
    except Exception as e:  # torch raises many kinds for a corrupt file
        reason = (str(e).strip().splitlines() or [""])[0].split(". ")[0]
        raise ScenarioError(
            str(path), "checkpoint", str(path), f"could not be read ({type(e).__name__}: {reason})"
        ) from None
    if not isinstance(state, dict) or "run" not in state:
        raise ScenarioError(str(path), "checkpoint", str(path), "is no training checkpoint")
    return state


def _save_checkpoint(path: pathlib.Path, **state) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    torch.save(state, tmp)
    tmp.replace(path)


def _plot_learning_curves(history: list[dict], path: pathlib.Path) -> None:
    # A Figure with its own Agg canvas: no global matplotlib backend is selected.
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
        name: int(
            sum(positive_heads(h, d.image_shape, LABEL_VISIBLE_FRACTION).sum() for h in d.heads)
        )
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
                state = load_checkpoint(checkpoint)
                if state["run"] != json.loads(json.dumps(run_key)):
                    raise ScenarioError(
                        str(checkpoint),
                        "checkpoint",
                        str(checkpoint),
                        f"belongs to another run: {state['run']!r}",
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
                    f"err {m['mean_error_px']:.2f} px; vis >= {IN_VIEW_VISIBLE_FRACTION}: P "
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
        "noise_variety": NOISE_VARIETY,
        "score_threshold": EVAL_SCORE_THRESHOLD,
        "history": history,
        "final": history[-1],
        "val_by_threshold": {f"{t:g}": final[t] for t in REPORT_THRESHOLDS},
        "data_seconds": data_seconds,
        "train_seconds": train_seconds,
        "torch_version": torch.__version__,
        "num_threads": run_threads,
        "definition": (
            f"positives: heads with visible_fraction >= {LABEL_VISIBLE_FRACTION} centred in the "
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
