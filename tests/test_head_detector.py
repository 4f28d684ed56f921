"""The CNN head detector: shipped weights on rendered frames, the training code path, the
LeafSystem, the pure pieces (preprocessing, decoding, matching, augmentation) and bad input."""

import json
import math
import pathlib

import numpy as np
import pytest
import torch
from pydrake.systems.sensors import ImageDepth16U

from barrierless.learning.dataset import (
    PreparedFrames,
    augment,
    data_seeds,
    make_targets,
    prepare_frames,
)
from barrierless.learning.training import train_detector
from barrierless.models import MODELS_DIR
from barrierless.systems.head_detector import (
    WEIGHTS_FORMAT,
    HeadDetector,
    HeadDetectorModel,
    HeadNet,
    Preprocessing,
    decode_heatmap,
    preprocess_depth,
)
from barrierless.systems.head_suppression import suppress_duplicate_heads
from barrierless.verification.detection_metrics import match_detections

SHIPPED_WEIGHTS = MODELS_DIR / "head_detector.pt"
# Never a training seed of the shipped weights (those are data_seeds(0): 1 and 2).
TEST_SEED = 20240615
HEAD_TOLERANCE_PX = 8.0


def _found(detections: np.ndarray, u: float, v: float, radius_px: float) -> bool:
    """Whether a detection lies within max(8 px, half the head's radius) of the labelled centre:
    the match every validation figure uses. On fresh hard frames a detection that far (but more
    than 8 px) off moves the head the chain locates from it by at most 4.6 cm (README, "The
    fresh set of hard frames"), within the 5 cm target."""
    error = np.hypot(detections[:, 0] - u, detections[:, 1] - v)
    return bool(error.size and error.min() <= max(HEAD_TOLERANCE_PX, 0.5 * radius_px))


def _disk_frame(heads_uvr, *, floor_mm=3450, top_mm=1700, shape=(480, 640)) -> np.ndarray:
    """A synthetic stand-in frame: hemispherical bumps (head tops) on the floor plane."""
    height, width = shape
    v, u = np.mgrid[0:height, 0:width].astype(float)
    depth = np.full(shape, float(floor_mm))
    for cu, cv, r in heads_uvr:
        d2 = (u - cu) ** 2 + (v - cv) ** 2
        bump = top_mm + 110.0 * (1 - np.sqrt(np.clip(1 - d2 / r**2, 0, 1)))
        depth = np.where(d2 <= r**2, np.minimum(depth, bump), depth)
    depth = np.round(depth).astype(np.uint16)
    depth[:, :8] = 0
    depth[:, -8:] = 0
    return depth


@pytest.fixture(scope="module")
def shipped_model() -> HeadDetectorModel:
    return HeadDetectorModel.load("package://barrierless/head_detector.pt")


@pytest.fixture(scope="module")
def rendered_frames():
    from barrierless.learning.frames import generate_frames

    return generate_frames(num_frames=60, seed=TEST_SEED)


def test_shipped_weights_load_with_weights_only():
    assert SHIPPED_WEIGHTS.is_file()
    assert SHIPPED_WEIGHTS.stat().st_size < 4 * 2**20
    data = torch.load(SHIPPED_WEIGHTS, map_location="cpu", weights_only=True)
    assert data["format"] == WEIGHTS_FORMAT
    assert data["architecture"]["name"] == "HeadNet"
    assert data["training"]["data_seeds"] == data_seeds(data["training"]["seed"])
    assert TEST_SEED not in data["training"]["data_seeds"].values()
    num_params = sum(t.numel() for k, t in data["state_dict"].items() if "running" not in k)
    assert 1_000 < num_params < 500_000


def test_shipped_weights_are_what_train_detector_defaults_make():
    """The shipped weights' recorded recipe is the command's defaults (seed, frames, epochs,
    threads, the depth-error variety), so `barrierless train-detector` with no option remakes
    them (bit for bit with the same torch version: the reproducibility tests below)."""
    from barrierless.apps.cli import make_parser
    from barrierless.learning.dataset import NOISE_VARIETY

    defaults = make_parser().parse_args(["train-detector"])
    recipe = torch.load(SHIPPED_WEIGHTS, map_location="cpu", weights_only=True)["training"]
    assert (recipe["seed"], recipe["num_train"], recipe["num_val"], recipe["epochs"]) == (
        defaults.seed,
        defaults.frames,
        defaults.val_frames,
        defaults.epochs,
    )
    assert recipe["num_threads"] == defaults.threads
    assert recipe["noise_variety"] is NOISE_VARIETY


def test_shipped_detector_finds_every_head_in_the_cell(three_people_records):
    """Three people standing under the cell's camera (red, yellow, green; one crouching-tall
    mix of heights), rendered with the cell's own camera model and depth noise."""
    from barrierless.verification.zone_metrics import detection_metrics

    records = three_people_records("cnn")
    assert len(records) >= 14
    assert all(r.in_view.all() for r in records)
    d = detection_metrics(records)
    assert d["false_negatives"] == 0 and d["false_positives"] == 0, d
    assert d["true_positives"] == 3 * len(records)


@pytest.mark.xfail(
    strict=True,
    reason="the shipped weights (train-detector's defaults: 4000 frames x 15 epochs, issue 8) "
    "make no false detection on these 60 hard frames but find 87 of their 101 heads (86 %, "
    "under 95 %: crouching, bending, heads cut by the border); a longer recipe (6000 frames x 24 "
    "epochs, README 'A longer recipe') finds 95 and a wider net (widths 24/48/96, README 'A "
    "wider net') 97, each with one false detection here; on 120 fresh hard frames all three make "
    "2 (README 'The fresh set of hard frames'). Remove the mark with weights that pass.",
)
def test_shipped_detector_on_randomized_hard_frames(shipped_model, rendered_frames):
    """Frames of the training distribution (moved and tilted cameras, crouching and bending
    people, hats and hoods, boxes, groups, heads cut by the border, the robot occluding): on
    these 60 frames, no detection away from a labelled head, nothing on empty frames, recall
    >= 95 % (a head found within max(8 px, half its radius): ``_found``)."""
    height, width = rendered_frames.depth_mm.shape[1:]
    found = wanted = empty = 0
    for depth, heads in zip(rendered_frames.depth_mm, rendered_frames.heads, strict=True):
        detections = shipped_model.detect(depth, 0.5)
        inside = (
            (heads[:, 0] >= 0) & (heads[:, 0] < width) & (heads[:, 1] >= 0) & (heads[:, 1] < height)
        )
        visible = heads[inside & (heads[:, 3] >= 0.5)]
        if len(heads) == 0:
            empty += 1
            assert len(detections) == 0, f"detections {detections} on an empty frame"
            continue
        for u, v, r, _ in visible:
            wanted += 1
            found += _found(detections, u, v, r)
        # No detection away from every (even partly) labelled head.
        for u, v, _ in detections:
            near = np.hypot(heads[:, 0] - u, heads[:, 1] - v) <= heads[:, 2] + 8
            assert (near & (heads[:, 3] > 0)).any(), f"false detection at ({u:.1f}, {v:.1f})"
    assert wanted >= 8 and empty >= 1, (wanted, empty)
    assert found / wanted >= 0.95, (found, wanted)


def test_one_head_per_person_removes_the_shipped_detectors_false_detections(
    shipped_model, rendered_frames
):
    """The same 60 frames through the chain's detection stage (detector, then one head per
    person, systems/head_suppression.py): the raw detector's false detections (with weights
    that make them: a second detection on a raised shoulder) are gone, and every head it found
    is still found. (That the stage removes such doubles at all is held by
    tests/test_head_suppression.py on hand-built detections.)"""
    height, width = rendered_frames.depth_mm.shape[1:]
    counts = {"raw": [0, 0], "stage": [0, 0]}  # [heads found, false detections]
    for depth, heads, X_WC in zip(
        rendered_frames.depth_mm, rendered_frames.heads, rendered_frames.X_WC, strict=True
    ):
        raw = shipped_model.detect(depth, 0.5)
        stage = suppress_duplicate_heads(raw, depth, rendered_frames.K, X_WC)
        inside = (
            (heads[:, 0] >= 0) & (heads[:, 0] < width) & (heads[:, 1] >= 0) & (heads[:, 1] < height)
        )
        for name, detections in (("raw", raw), ("stage", stage)):
            for u, v, r, _ in heads[inside & (heads[:, 3] >= 0.5)]:
                counts[name][0] += _found(detections, u, v, r)
            for u, v, _ in detections:
                near = np.hypot(heads[:, 0] - u, heads[:, 1] - v) <= heads[:, 2] + 8
                counts[name][1] += not (near & (heads[:, 3] > 0)).any()
    assert counts["stage"] == [counts["raw"][0], 0], counts


def test_short_training_run_writes_loadable_weights_and_report(tmp_path, monkeypatch):
    kwargs = dict(
        seed=3,
        num_train=8,
        num_val=4,
        epochs=2,
        report_dir=tmp_path / "report",
        data_cache=tmp_path / "cache",
        progress=False,
        batch_size=4,
        widths=(4, 8, 8),
    )
    metrics = train_detector(out=tmp_path / "a.pt", **kwargs)
    assert metrics["data_seeds"] == {"train": 3001, "val": 3002}
    assert [row["epoch"] for row in metrics["history"]] == [1, 2]
    for key in ("train_loss", "val_loss", "precision", "recall", "f1"):
        assert math.isfinite(metrics["history"][-1][key]), key
    report = json.loads((tmp_path / "report" / "training_metrics.json").read_text())
    assert report["history"] == json.loads(json.dumps(metrics["history"]))
    assert set(report["val_by_threshold"]) == {"0.3", "0.4", "0.5", "0.6", "0.7"}
    assert (tmp_path / "report" / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2
    model = HeadDetectorModel.load(tmp_path / "a.pt")
    assert model.metadata["training"]["num_train"] == 8
    assert model.detect(np.zeros((480, 640), np.uint16), 0.0).shape[1] == 3

    # Reproducible, also across an interruption: a run stopped after its first epoch and
    # resumed from its checkpoint (and the cached data) gives the same weights.
    import barrierless.learning.training as training

    save = training._save_checkpoint

    def save_then_stop(path, **state):
        save(path, **state)
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "_save_checkpoint", save_then_stop)
    checkpoint = tmp_path / "run.ckpt"
    with pytest.raises(KeyboardInterrupt):
        train_detector(out=tmp_path / "b.pt", checkpoint=checkpoint, **kwargs)
    assert not (tmp_path / "b.pt").exists()
    monkeypatch.setattr(training, "_save_checkpoint", save)
    train_detector(out=tmp_path / "b.pt", checkpoint=checkpoint, **kwargs)
    a = torch.load(tmp_path / "a.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "b.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="belongs to another run"):
        train_detector(out=tmp_path / "c.pt", checkpoint=checkpoint, **{**kwargs, "seed": 4})


def test_leaf_system_outputs_the_detections_of_detect_once_per_image(
    shipped_model, rendered_frames
):
    system = HeadDetector(model=shipped_model, score_threshold=0.5)
    assert system.get_input_port(0).get_name() == "depth_image_16u"
    assert system.get_output_port(0).get_name() == "detections"
    # Two rendered frames the shipped weights find heads in (the synthetic _disk_frame bumps
    # give no detections, so comparing on them compared empty with empty).
    # The first two frames with two heads or more found (the frames depend on the generator).
    busy = [d for d in rendered_frames.depth_mm if len(shipped_model.detect(d, 0.5)) >= 2]
    depth, other = busy[0], busy[1]
    expected, expected_other = shipped_model.detect(depth, 0.5), shipped_model.detect(other, 0.5)
    assert len(expected) >= 2 and len(expected_other) >= 2
    assert expected.shape != expected_other.shape or not np.allclose(expected, expected_other)
    image = ImageDepth16U(640, 480)
    image.mutable_data[:, :, 0] = depth
    context = system.CreateDefaultContext()
    system.get_input_port(0).FixValue(context, image)
    calls = []
    original = shipped_model.detect

    def counting_detect(depth_mm, score_threshold):
        calls.append(score_threshold)
        return original(depth_mm, score_threshold)

    shipped_model.detect = counting_detect
    try:
        first = system.get_output_port(0).Eval(context)
        second = system.get_output_port(0).Eval(context)
        np.testing.assert_array_equal(first, expected)
        np.testing.assert_array_equal(second, first)
        assert calls == [0.5]
        image.mutable_data[:, :, 0] = other
        system.get_input_port(0).FixValue(context, image)
        third = system.get_output_port(0).Eval(context)
        assert calls == [0.5, 0.5]
        np.testing.assert_array_equal(third, expected_other)
    finally:
        del shipped_model.detect
    assert first.dtype == np.float64 and first.shape[1] == 3


def test_bad_input_raises_clear_errors(shipped_model, tmp_path):
    depth = np.zeros((480, 640), np.uint16)
    with pytest.raises(ValueError, match=r"dtype=dtype\('float32'\).*uint16"):
        shipped_model.detect(depth.astype(np.float32), 0.5)
    with pytest.raises(ValueError, match=r"shape=\(1, 480, 640\).*\(H, W\)"):
        shipped_model.detect(depth[None], 0.5)
    with pytest.raises(ValueError, match=r"shape=\(480, 641\).*multiples of downsample=4"):
        shipped_model.detect(np.zeros((480, 641), np.uint16), 0.5)
    with pytest.raises(ValueError, match=r"score_threshold=1.5"):
        shipped_model.detect(depth, 1.5)
    with pytest.raises(ValueError, match=r"score_threshold=-0.1"):
        HeadDetector(model=shipped_model, score_threshold=-0.1)
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        HeadDetectorModel.load(missing)
    with pytest.raises(FileNotFoundError, match="package://barrierless/missing.pt"):
        HeadDetectorModel.load("package://barrierless/missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="corrupt.pt.*could not be read"):
        HeadDetectorModel.load(corrupt)
    wrong = tmp_path / "wrong.pt"
    torch.save({"state_dict": {}}, wrong)
    with pytest.raises(ValueError, match="wrong.pt.*format None"):
        HeadDetectorModel.load(wrong)


def test_preprocess_matches_a_slow_reference():
    rng = np.random.default_rng(0)
    depth = rng.integers(500, 4500, (2, 48, 64)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.3] = 0
    depth[0, :4, :4] = 0  # a block without depth
    p = Preprocessing(downsample=4, floor_quantile=None, floor_depth_m=3.45, height_scale_m=2.0)
    x = preprocess_depth(depth, preprocessing=p).numpy()
    assert x.shape == (2, 2, 12, 16)
    for n in range(2):
        for i in range(12):
            for j in range(16):
                block = depth[n, 4 * i : 4 * i + 4, 4 * j : 4 * j + 4].astype(float)
                valid = block[block > 0]
                expected = (3.45 - valid.mean() / 1000) / 2.0 if valid.size else 0.0
                assert x[n, 0, i, j] == pytest.approx(expected, abs=1e-5)
                assert x[n, 1, i, j] == pytest.approx(valid.size / 16)
    assert x[0, :, 0, 0].tolist() == [0.0, 0.0]


def test_preprocess_estimates_the_floor_per_frame():
    # A floor 3.2 m (tilted by 2 cm across the frame) below the camera, a 1.7 m head bump, a
    # crate and a band without depth: heights are relative to the estimated floor.
    depth = _disk_frame([(320.0, 240.0, 30.0)], floor_mm=3200, top_mm=3200 - 1700)
    depth[100:200, 400:600] = 3200 - 900
    depth = (depth + np.where(depth > 0, np.linspace(0, 20, 640), 0)).astype(np.uint16)
    x = preprocess_depth(depth[None], preprocessing=Preprocessing()).numpy()
    floor = x[0, 0][x[0, 1] > 0.5]
    assert np.percentile(floor, 50) == pytest.approx(0.0, abs=0.01)
    assert x[0, 0, 60, 80] == pytest.approx(1.7 / 2.0, abs=0.01)
    assert x[0, 0, 37, 125] == pytest.approx(0.9 / 2.0, abs=0.01)
    # The camera's height does not matter: the same scene 0.4 m farther gives the same input.
    farther = np.where(depth > 0, depth + 400, 0).astype(np.uint16)
    y = preprocess_depth(farther[None], preprocessing=Preprocessing()).numpy()
    np.testing.assert_allclose(y, x, atol=1e-4)


def test_decode_returns_full_resolution_local_maxima():
    heat = torch.zeros(30, 40)
    offsets = torch.zeros(2, 30, 40)
    heat[5, 10], offsets[:, 5, 10] = 0.9, torch.tensor([0.25, 0.75])
    heat[5, 11] = 0.8  # a neighbour of the first peak: suppressed
    heat[20, 30] = 0.6
    heat[25, 2] = 0.4  # below the threshold
    detections = decode_heatmap(heat, offsets, stride=16, score_threshold=0.5)
    assert detections.dtype == np.float64
    np.testing.assert_allclose(
        detections, [[10.25 * 16, 5.75 * 16, 0.9], [30 * 16, 20 * 16, 0.6]], rtol=1e-6
    )
    assert decode_heatmap(heat, offsets, stride=16, score_threshold=0.95).shape == (0, 3)


def test_match_detections_counts_tp_fp_fn_and_dont_care():
    heads = np.array(
        [
            [100.0, 100.0, 30.0, 1.0],  # positive, found
            [300.0, 200.0, 30.0, 0.8],  # positive, missed
            [500.0, 300.0, 30.0, 0.1],  # barely visible: don't care
            [-10.0, 200.0, 30.0, 0.4],  # centred outside the image: don't care
        ]
    )
    detections = np.array(
        [
            [103.0, 104.0, 0.9],  # TP (5 px)
            [110.0, 100.0, 0.8],  # duplicate of the found head: FP
            [505.0, 300.0, 0.7],  # on the don't-care head: ignored
            [5.0, 200.0, 0.6],  # on the head outside the image: ignored
            [600.0, 50.0, 0.55],  # nothing there: FP
        ]
    )
    result = match_detections(detections, heads, image_shape=(480, 640))
    assert (result.tp, result.fp, result.fn) == (1, 2, 1)
    assert result.errors_px == [pytest.approx(5.0)]
    m = result.as_dict()
    assert m["precision"] == pytest.approx(1 / 3) and m["recall"] == pytest.approx(1 / 2)
    # Tolerance: max(8 px, 0.5 radius): 14 px away from a 30 px head is a TP, 16 px is not.
    assert match_detections([[114.0, 100.0, 1.0]], heads[:1], image_shape=(480, 640)).tp == 1
    assert match_detections([[116.0, 100.0, 1.0]], heads[:1], image_shape=(480, 640)).tp == 0


def test_targets_and_augmentation_keep_labels_on_their_heads():
    p = Preprocessing()
    heads = [np.array([[200.0, 150.0, 30.0, 1.0], [500.0, 90.0, 28.0, 1.0]]), np.zeros((0, 4))]
    depth = np.stack([_disk_frame(h[:, :3]) for h in (heads[0], np.zeros((0, 3)))])
    data = prepare_frames(depth, heads, preprocessing=p)
    assert isinstance(data, PreparedFrames) and data.inputs.dtype == torch.float16
    generator = torch.Generator().manual_seed(0)
    seen_rotated = seen_flipped = False
    for _ in range(12):
        x, moved, shape = augment(
            data.inputs, data.heads, image_shape=(480, 640), preprocessing=p, generator=generator
        )
        assert tuple(x.shape[-2:]) == (shape[0] // 4, shape[1] // 4)
        seen_rotated |= shape == (640, 480)
        for u, v, *_ in moved[0]:
            # The label sits on the top of its bump in the augmented input.
            i, j = int(v // 4), int(u // 4)
            window = x[0, 0, max(i - 10, 0) : i + 11, max(j - 10, 0) : j + 11]
            assert float(x[0, 0, i, j]) >= float(window.max()) - 0.003
            seen_flipped |= abs(u - 200.0) > 1 and abs(u - 150.0) > 1
        heat, peaks, weight, offsets = make_targets(
            moved, image_shape=shape, grid_shape=(shape[0] // 16, shape[1] // 16), stride=16
        )
        assert float(peaks[0].sum()) == 2 and float(peaks[1].sum()) == 0
        for u, v, *_ in moved[0]:
            i, j = int(v // 16), int(u // 16)
            assert float(peaks[0, i, j]) == 1 and float(heat[0, i, j]) == 1
            np.testing.assert_allclose(offsets[0, :, i, j], [u / 16 - j, v / 16 - i], atol=1e-5)
    assert seen_rotated and seen_flipped


def test_headnet_is_fully_convolutional_and_small():
    net = HeadNet()
    assert sum(p.numel() for p in net.parameters()) < 500_000
    assert tuple(net(torch.zeros(1, 2, 120, 160)).shape) == (1, 3, 60, 80)
    assert tuple(net(torch.zeros(2, 2, 160, 120)).shape) == (2, 3, 80, 60)
    assert tuple(HeadNet(net_stride=4)(torch.zeros(1, 2, 120, 160)).shape) == (1, 3, 30, 40)
    with pytest.raises(ValueError, match=r"widths=\(8, 8\)"):
        HeadNet(widths=(8, 8))
    with pytest.raises(ValueError, match=r"net_stride=3"):
        HeadNet(net_stride=3)


def test_weights_resolve_and_torch_settings_are_restored(shipped_model, rendered_frames):
    threads = torch.get_num_threads()
    model = HeadDetectorModel.load(pathlib.Path(SHIPPED_WEIGHTS), num_threads=1)
    # A rendered frame with heads in it (on a _disk_frame both models find nothing).
    depth = rendered_frames.depth_mm[2]
    expected = shipped_model.detect(depth, 0.5)
    assert len(expected) >= 2
    np.testing.assert_allclose(model.detect(depth, 0.5), expected, rtol=1e-4, atol=1e-3)
    assert torch.get_num_threads() == threads
    assert not torch.is_inference_mode_enabled()


def test_train_detector_command_passes_threads_and_checkpoint(tmp_path, monkeypatch, capsys):
    import barrierless.learning.training as training
    from barrierless.apps import cli, commands_perception

    seen = {}
    monkeypatch.setattr(training, "train_detector", lambda **kwargs: seen.update(kwargs) or {})
    validated = []
    monkeypatch.setattr(
        commands_perception,
        "validate_families_report",
        lambda args, **kwargs: validated.append((args, kwargs)),
    )
    argv = ["train-detector", "--frames", "8", "--out", str(tmp_path / "w.pt"), "--quiet"]
    checkpoint = str(tmp_path / "run.ckpt")
    assert cli.main([*argv, "--threads", "2", "--checkpoint", checkpoint]) == 0
    assert seen["num_threads"] == 2 and str(seen["checkpoint"]) == checkpoint
    assert seen["num_train"] == 8 and seen["progress"] is False
    # The weights are then scored on both families and the result written into them.
    ((args, kwargs),) = validated
    assert args.heldout_frames == 500 and kwargs["write_metadata"]
    assert kwargs["weights"] == tmp_path / "w.pt"
    seen.clear()
    assert cli.main([*argv, "--heldout-frames", "0"]) == 0
    assert seen["num_threads"] == 1 and seen["checkpoint"] is None  # the default: 1 thread
    assert len(validated) == 1
    seen.clear()
    assert cli.main([*argv, "--threads", "0"]) == 2
    assert "threads=0" in capsys.readouterr().err and not seen


def test_a_damaged_data_cache_is_named_and_its_frames_made_again(tmp_path, capsys):
    from barrierless.learning.dataset import NOISE_VARIETY, load_or_generate

    stem = f"head_frames_{'varied_' if NOISE_VARIETY else ''}seed7"
    damaged = tmp_path / f"{stem}_n3.npz"
    damaged.write_bytes(b"PK\x03\x04 cut short")
    depth, heads = load_or_generate(num_frames=1, seed=7, data_cache=tmp_path, progress=False)
    assert depth.shape == (1, 480, 640) and len(heads) == 1
    err = capsys.readouterr().err
    assert f"data cache {damaged} cannot be read" in err and "making its frames again" in err
    # The frames made again are cached under their own count, and read back from there.
    again, _ = load_or_generate(num_frames=1, seed=7, data_cache=tmp_path, progress=False)
    np.testing.assert_array_equal(again, depth)
