"""CNN head detector for the overhead depth camera (CenterNet-style, fully convolutional).

The chain of one 640 x 480 depth frame (``uint16`` millimetres, 0 = no depth):

1. **Preprocess** (:func:`preprocess_depth`): the frame is averaged over ``downsample`` x
   ``downsample`` blocks *counting valid pixels only*; the floor's depth is estimated per
   frame (a high quantile of the block depths: the camera looks down, the floor is the
   farthest large surface), and each block becomes its height above that floor over
   ``height_scale_m``. Two channels at 160 x 120: the normalized height (0 where a block has
   no valid pixel) and the block's valid fraction (the "valid mask": no depth is explicit,
   never a height).
2. **Net** (:class:`HeadNet`): a small encoder (three stride-2 stages) with upsampling
   stages; its outputs at stride ``net_stride`` of its input (``stride`` = downsample x
   net_stride full-resolution pixels) are a heatmap logit of head centres and a 2-channel
   sub-cell offset.
3. **Decode** (:func:`decode_heatmap`): local maxima of the sigmoid heatmap (3 x 3
   max-pool non-maximum suppression) at or above a threshold, plus their offsets, as
   ``[u, v, score]`` rows in full-resolution pixel coordinates.

A heatmap cell ``(row i, column j)`` with offset ``(o_u, o_v)`` stands for the head centre
``u = (j + o_u) * stride``, ``v = (i + o_v) * stride``: the training target of a head at
``(u, v)`` is the cell ``j = floor(u / stride)``, ``i = floor(v / stride)`` with offset
``(u / stride - j, v / stride - i)``.

Weights files (``head_detector.pt``) are dicts readable with ``torch.load(...,
weights_only=True)``: ``format``, ``state_dict``, ``architecture``, ``preprocessing`` and
the ``training`` record of :func:`barrierless.learning.training.train_detector`.

Threads: :class:`HeadDetectorModel` runs with ``torch.get_num_threads()`` unless it is given
``num_threads``; then it sets that many intra-op threads around each call and restores the
previous count afterwards (``torch.set_num_threads`` is process-wide). Nothing here changes
torch settings at import time. On a machine whose cores are busy with other processes, fewer
threads than torch's default (one per core) can be much faster: pass ``num_threads=1``.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import numbers
import pathlib

import numpy as np
import torch.nn.functional as F
from pydrake.common.value import AbstractValue
from pydrake.systems.sensors import ImageDepth16U

from barrierless.models import resolve_weights_path
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.torch_import import torch

WEIGHTS_FORMAT = "barrierless.head_detector/1"
"""The ``format`` entry of a weights file this module reads and writes."""


@dataclasses.dataclass(frozen=True)
class Preprocessing:
    """How a depth frame becomes the net's input (stored in the weights file).

    Attributes:
        downsample: Block size of the valid-pixel average, pixels (640 x 480 -> 160 x 120).
        floor_quantile: The floor's depth is estimated per frame as this quantile of the
            mean depths of the blocks that are at least half valid (the floor is the farthest
            large surface the camera sees); None uses ``floor_depth_m`` for every frame.
        floor_depth_m: Depth of the floor, metres, when ``floor_quantile`` is None or a frame
            has no block to estimate it from (3.45 m: the camera's height in
            :func:`barrierless.scenario.default_camera`).
        height_scale_m: Heights above the floor are divided by this, metres.
    """

    downsample: int = 4
    floor_quantile: float | None = 0.9
    floor_depth_m: float = 3.45
    height_scale_m: float = 2.0

    def __post_init__(self):
        if not (isinstance(self.downsample, int) and self.downsample >= 1):
            raise ValueError(f"downsample={self.downsample!r} must be an int >= 1")
        if self.floor_quantile is not None and not 0 < self.floor_quantile <= 1:
            raise ValueError(f"floor_quantile={self.floor_quantile!r} must be in (0, 1] or None")
        if not (math.isfinite(self.floor_depth_m) and self.floor_depth_m > 0):
            raise ValueError(f"floor_depth_m={self.floor_depth_m!r} must be > 0")
        if not (math.isfinite(self.height_scale_m) and self.height_scale_m > 0):
            raise ValueError(f"height_scale_m={self.height_scale_m!r} must be > 0")


def check_depth_frames(depth_mm: np.ndarray, *, downsample: int, batched: bool) -> None:
    """Raises ValueError unless ``depth_mm`` is uint16 (H, W) (or (N, H, W) when batched) with
    H and W positive multiples of ``downsample``."""
    ndim = 3 if batched else 2
    what = "(N, H, W)" if batched else "(H, W)"
    if not isinstance(depth_mm, np.ndarray):
        raise ValueError(
            f"depth_mm must be a numpy array {what} of uint16 millimetres, got {type(depth_mm)!r}"
        )
    if depth_mm.dtype != np.uint16:
        raise ValueError(
            f"depth_mm.dtype={depth_mm.dtype!r} must be uint16 (millimetres, 0 = no depth)"
        )
    if depth_mm.ndim != ndim:
        raise ValueError(f"depth_mm.shape={depth_mm.shape!r} must be {what}")
    h, w = depth_mm.shape[-2:]
    if h == 0 or w == 0 or h % downsample or w % downsample:
        raise ValueError(
            f"depth_mm.shape={depth_mm.shape!r}: H and W must be positive multiples of "
            f"downsample={downsample!r}"
        )


def preprocess_depth(depth_mm: np.ndarray, *, preprocessing: Preprocessing) -> torch.Tensor:
    """Turns depth frames into the net's 2-channel input (see the module docstring).

    Args:
        depth_mm: (N, H, W) uint16 millimetres, 0 = no depth; H and W multiples of
            ``preprocessing.downsample``.
        preprocessing: The input transform.

    Returns:
        (N, 2, H / downsample, W / downsample) float32: normalized height, valid fraction.

    Raises:
        ValueError: Wrong dtype or shape.
    """
    check_depth_frames(depth_mm, downsample=preprocessing.downsample, batched=True)
    p = preprocessing
    depth = torch.from_numpy(depth_mm.astype(np.float32)).unsqueeze(1)
    # Invalid pixels hold 0, so the block sum of depth is the sum over its valid pixels.
    valid = depth.clamp(max=1.0)
    if p.downsample > 1:
        depth = F.avg_pool2d(depth, p.downsample)
        valid = F.avg_pool2d(valid, p.downsample)
    mean_depth_m = depth.mul_(0.001).div_(valid.clamp(min=1e-6))
    floor_m = estimate_floor_depth(mean_depth_m[:, 0], valid[:, 0], preprocessing=p)
    # Height above the floor / scale of the block's mean valid depth; 0 where none is valid.
    height = (floor_m[:, None, None, None] - mean_depth_m).mul_(valid > 0)
    return torch.cat([height.div_(p.height_scale_m), valid], dim=1)


def estimate_floor_depth(
    mean_depth_m: torch.Tensor, valid: torch.Tensor, *, preprocessing: Preprocessing
) -> torch.Tensor:
    """The floor depth of each frame (see :class:`Preprocessing`).

    Args:
        mean_depth_m: (N, h, w) mean valid depth of each block, metres.
        valid: (N, h, w) valid fraction of each block.
        preprocessing: The input transform.

    Returns:
        (N,) floor depths, metres.
    """
    p = preprocessing
    floor_m = torch.full((mean_depth_m.shape[0],), p.floor_depth_m)
    if p.floor_quantile is None:
        return floor_m
    for n in range(mean_depth_m.shape[0]):
        values = mean_depth_m[n][valid[n] >= 0.5]
        if values.numel():
            k = max(1, math.ceil(p.floor_quantile * values.numel()))
            floor_m[n] = torch.kthvalue(values, k).values
    return floor_m


def _conv(c_in: int, c_out: int, stride: int = 1) -> torch.nn.Sequential:
    return torch.nn.Sequential(
        torch.nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        torch.nn.BatchNorm2d(c_out),
        torch.nn.ReLU(inplace=True),
    )


class HeadNet(torch.nn.Module):
    """A tiny fully-convolutional CenterNet for overhead depth.

    Encoder: three stages of widths ``widths = (c0, c1, c2)``, two 3 x 3 conv + BN + ReLU
    each, the first strided, to 1/8 of the input. Decoder: nearest upsampling to 1/4, added to
    a 1 x 1 projection of the 1/4 features, and a 3 x 3 conv; with ``net_stride = 2`` one more
    such step to 1/2 (at c0 channels). Head: a 3 x 3 conv and a 1 x 1 conv to 3 channels
    (heatmap logit, offset u, offset v) at 1/``net_stride`` of the input.

    Args:
        in_channels: Input channels (2: height, valid fraction).
        widths: Channels of the three encoder stages.
        net_stride: Output stride relative to the input, 4 or 2.
    """

    def __init__(
        self,
        *,
        in_channels: int = 2,
        widths: tuple[int, int, int] = (16, 32, 64),
        net_stride: int = 2,
    ):
        super().__init__()
        if len(widths) != 3 or any(int(c) < 1 for c in widths):
            raise ValueError(f"widths={widths!r} must be 3 positive channel counts")
        if in_channels < 1:
            raise ValueError(f"in_channels={in_channels!r} must be >= 1")
        if net_stride not in (2, 4):
            raise ValueError(f"net_stride={net_stride!r} must be 2 or 4")
        c0, c1, c2 = (int(c) for c in widths)
        self.in_channels = int(in_channels)
        self.widths = (c0, c1, c2)
        self.net_stride = int(net_stride)
        self.stage1 = torch.nn.Sequential(_conv(in_channels, c0, 2), _conv(c0, c0))
        self.stage2 = torch.nn.Sequential(_conv(c0, c1, 2), _conv(c1, c1))
        self.stage3 = torch.nn.Sequential(_conv(c1, c2, 2), _conv(c2, c2))
        self.lateral = torch.nn.Conv2d(c2, c1, 1)
        self.skip = torch.nn.Conv2d(c1, c1, 1, bias=False)
        self.fuse = _conv(c1, c1)
        c_out = c1
        if net_stride == 2:
            self.lateral2 = torch.nn.Conv2d(c1, c0, 1)
            self.skip2 = torch.nn.Conv2d(c0, c0, 1, bias=False)
            self.fuse2 = _conv(c0, c0)
            c_out = c0
        self.head = torch.nn.Sequential(_conv(c_out, c_out), torch.nn.Conv2d(c_out, 3, 1))
        with torch.no_grad():
            # CenterNet's prior: every cell starts at a heatmap probability of 0.1.
            self.head[-1].bias.zero_()
            self.head[-1].bias[0] = -math.log((1 - 0.1) / 0.1)

    def architecture(self) -> dict:
        """The constructor arguments (stored in the weights file)."""
        return {
            "name": "HeadNet",
            "in_channels": self.in_channels,
            "widths": list(self.widths),
            "net_stride": self.net_stride,
        }

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, in_channels, H, W) -> (N, 3, ~H / net_stride, ~W / net_stride) raw outputs:
        heatmap logit, offset u, offset v."""
        x1 = self.stage1(x)
        x2 = self.stage2(x1)
        x3 = self.stage3(x2)
        up = F.interpolate(self.lateral(x3), size=x2.shape[-2:], mode="nearest")
        y = self.fuse(up + self.skip(x2))
        if self.net_stride == 2:
            up = F.interpolate(self.lateral2(y), size=x1.shape[-2:], mode="nearest")
            y = self.fuse2(up + self.skip2(x1))
        return self.head(y)


def fuse_batchnorm(net: HeadNet) -> torch.nn.Module:
    """An inference-only copy of ``net`` (eval mode) with every BatchNorm folded into its conv."""
    fused = copy.deepcopy(net).eval()

    def fold(module: torch.nn.Module):
        for name, child in module.named_children():
            if (
                isinstance(child, torch.nn.Sequential)
                and len(child) >= 2
                and isinstance(child[0], torch.nn.Conv2d)
                and isinstance(child[1], torch.nn.BatchNorm2d)
            ):
                conv = torch.nn.utils.fusion.fuse_conv_bn_eval(child[0], child[1])
                setattr(module, name, torch.nn.Sequential(conv, *list(child)[2:]))
            else:
                fold(child)

    fold(fused)
    return fused


def decode_heatmap(
    heatmap: torch.Tensor, offsets: torch.Tensor, *, stride: float, score_threshold: float
) -> np.ndarray:
    """Head detections from one frame's net outputs.

    Args:
        heatmap: (h, w) heatmap probabilities (after the sigmoid).
        offsets: (2, h, w) sub-cell offsets (u, v), in cells.
        stride: Full-resolution pixels per cell.
        score_threshold: Local maxima scoring below this are dropped.

    Returns:
        (K, 3) float64 ``[u, v, score]`` in full-resolution pixels, by decreasing score.
    """
    pooled = F.max_pool2d(heatmap[None, None], 3, stride=1, padding=1)[0, 0]
    peaks = (heatmap == pooled) & (heatmap >= score_threshold)
    rows, cols = torch.nonzero(peaks, as_tuple=True)
    if rows.numel() == 0:
        return np.zeros((0, 3))
    scores = heatmap[rows, cols]
    u = (cols.to(torch.float32) + offsets[0, rows, cols]) * stride
    v = (rows.to(torch.float32) + offsets[1, rows, cols]) * stride
    detections = torch.stack([u, v, scores], dim=1).to(torch.float64).numpy()
    return detections[np.argsort(-detections[:, 2], kind="stable")]


def _check_score_threshold(score_threshold: float) -> float:
    if not (isinstance(score_threshold, numbers.Real) and 0.0 <= score_threshold <= 1.0):
        raise ValueError(f"score_threshold={score_threshold!r} must be in [0, 1]")
    return float(score_threshold)


class HeadDetectorModel:
    """A loaded head detector: preprocess, net and decode of one depth frame.

    Args:
        net: The trained network (it is copied, put in eval mode and BatchNorm-fused).
        preprocessing: The input transform the net was trained with.
        metadata: The weights file's content other than the state dict (for reports).
        num_threads: Intra-op threads during :meth:`detect` (restored afterwards); None runs
            with torch's current setting.
    """

    def __init__(
        self,
        *,
        net: HeadNet,
        preprocessing: Preprocessing,
        metadata: dict | None = None,
        num_threads: int | None = None,
    ):
        if num_threads is not None and not (isinstance(num_threads, int) and num_threads >= 1):
            raise ValueError(f"num_threads={num_threads!r} must be an int >= 1 or None")
        # BatchNorm folded into the convs, NHWC memory: about half the latency on CPU.
        self._net = fuse_batchnorm(net).to(memory_format=torch.channels_last)
        self._stride = preprocessing.downsample * net.net_stride
        self._preprocessing = preprocessing
        self._metadata = dict(metadata or {})
        self._num_threads = num_threads

    @property
    def preprocessing(self) -> Preprocessing:
        """The input transform."""
        return self._preprocessing

    @property
    def stride(self) -> int:
        """Full-resolution pixels per heatmap cell."""
        return self._stride

    @property
    def metadata(self) -> dict:
        """The weights file's metadata (architecture, preprocessing, training record)."""
        return self._metadata

    @staticmethod
    def load(path_or_url: str | pathlib.Path, *, num_threads: int | None = None):
        """Loads a weights file written by :func:`barrierless.learning.training.train_detector`.

        Args:
            path_or_url: A path or ``package://barrierless/<file>``.
            num_threads: See the class.

        Returns:
            The model.

        Raises:
            FileNotFoundError: No such file (the message names it).
            ValueError: The file is not a head detector weights file (the message names it).
        """
        path = resolve_weights_path(path_or_url)
        if not path.is_file():
            raise FileNotFoundError(
                f"head detector weights {str(path_or_url)!r} not found (looked for {path}); "
                "train them with `barrierless train-detector`"
            )
        with open(path, "rb") as f:
            head = f.read(8)
        # torch.save writes a zip archive (legacy files: a pickle, protocol 2+); anything else
        # is some other file, which torch's unpickler reports as a bare KeyError or IndexError.
        if not (head.startswith(b"PK\x03\x04") or head[:1] == b"\x80"):
            raise ValueError(
                f"head detector weights {str(path)!r} could not be read: not a torch file "
                f"(torch.save writes a zip archive; this file begins {head!r})"
            )
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises many kinds for a corrupt file.
            # torch's reasons run over paragraphs: their first sentence.
            reason = (str(e).strip().splitlines() or [""])[0].split(". ")[0]
            raise ValueError(
                f"head detector weights {str(path)!r} could not be read: "
                f"{type(e).__name__}: {reason}"
            ) from e
        if not isinstance(data, dict) or data.get("format") != WEIGHTS_FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ValueError(
                f"head detector weights {str(path)!r}: format {found!r} is not {WEIGHTS_FORMAT!r}"
            )
        try:
            architecture = dict(data["architecture"])
            if architecture.pop("name") != "HeadNet":
                raise ValueError(f"unknown architecture {data['architecture']!r}")
            net = HeadNet(
                in_channels=int(architecture["in_channels"]),
                widths=tuple(int(c) for c in architecture["widths"]),
                net_stride=int(architecture.get("net_stride", 4)),
            )
            net.load_state_dict(data["state_dict"])
            preprocessing = Preprocessing(**data["preprocessing"])
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ValueError(
                f"head detector weights {str(path)!r} are inconsistent: {type(e).__name__}: {e}"
            ) from e
        metadata = {k: v for k, v in data.items() if k != "state_dict"}
        return HeadDetectorModel(
            net=net, preprocessing=preprocessing, metadata=metadata, num_threads=num_threads
        )

    @contextlib.contextmanager
    def _threads(self):
        previous = torch.get_num_threads()
        if self._num_threads is None or self._num_threads == previous:
            yield
            return
        torch.set_num_threads(self._num_threads)
        try:
            yield
        finally:
            torch.set_num_threads(previous)

    def infer(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Runs the net on preprocessed inputs.

        Args:
            inputs: (N, 2, h, w) from :func:`preprocess_depth`.

        Returns:
            Heatmap probabilities (N, h / 4, w / 4) and offsets (N, 2, h / 4, w / 4).
        """
        with self._threads(), torch.inference_mode():
            out = self._net(inputs.contiguous(memory_format=torch.channels_last))
            return torch.sigmoid(out[:, 0]), out[:, 1:3]

    def detect(self, depth_mm: np.ndarray, score_threshold: float) -> np.ndarray:
        """Finds the head centres in one depth frame.

        Args:
            depth_mm: (H, W) uint16 depth, millimetres, 0 = no depth (H and W multiples of
                the preprocessing's downsample; 480 x 640 for the cell's camera).
            score_threshold: Detections scoring below this are dropped, in [0, 1].

        Returns:
            (K, 3) float64 ``[u, v, score]``: head-centre pixel (full resolution) and score,
            by decreasing score.

        Raises:
            ValueError: Wrong dtype or shape, or a threshold outside [0, 1].
        """
        score_threshold = _check_score_threshold(score_threshold)
        check_depth_frames(depth_mm, downsample=self._preprocessing.downsample, batched=False)
        with self._threads(), torch.inference_mode():
            inputs = preprocess_depth(depth_mm[None], preprocessing=self._preprocessing)
            out = self._net(inputs.contiguous(memory_format=torch.channels_last))
            return decode_heatmap(
                torch.sigmoid(out[0, 0]),
                out[0, 1:3],
                stride=self._stride,
                score_threshold=score_threshold,
            )

    def detect_batch(self, frames: list[np.ndarray], score_threshold: float) -> list[np.ndarray]:
        """:meth:`detect` of several frames with one net call per frame size.

        Args:
            frames: (H, W) uint16 depth frames, mm; an empty frame (size 0) has no detections.
            score_threshold: in [0, 1].

        Returns:
            Per frame, its (K, 3) ``[u, v, score]`` rows, as :meth:`detect` gives them.

        Raises:
            ValueError: a frame of the wrong dtype or shape, or a threshold outside [0, 1].
        """
        score_threshold = _check_score_threshold(score_threshold)
        results = [np.zeros((0, 3)) for _ in frames]
        by_shape: dict[tuple, list[int]] = {}
        for k, frame in enumerate(frames):
            if frame.size:
                check_depth_frames(frame, downsample=self._preprocessing.downsample, batched=False)
                by_shape.setdefault(frame.shape, []).append(k)
        with self._threads(), torch.inference_mode():
            for indices in by_shape.values():
                batch = np.stack([frames[k] for k in indices])
                inputs = preprocess_depth(batch, preprocessing=self._preprocessing)
                out = self._net(inputs.contiguous(memory_format=torch.channels_last))
                heatmaps = torch.sigmoid(out[:, 0])
                for row, k in enumerate(indices):
                    results[k] = decode_heatmap(
                        heatmaps[row],
                        out[row, 1:3],
                        stride=self._stride,
                        score_threshold=score_threshold,
                    )
        return results


class HeadDetector(WitnessFreeLeafSystem):
    """Detects operator heads in the overhead depth image.

    .. pydrake_system::
        name: HeadDetector
        input_ports:
        - depth_image_16u
        output_ports:
        - detections

    ``depth_image_16u``: a Drake ImageDepth16U (millimetres, 0 = no depth). ``detections``:
    a (K, 3) float64 numpy array ``[u, v, score]`` of head centres in image pixels, by
    decreasing score (see :meth:`HeadDetectorModel.detect`). The output depends on the image
    alone, so it is computed once per new image and cached.

    Args:
        model: The loaded detector.
        score_threshold: Detections scoring below this are dropped, in [0, 1].
    """

    def __init__(self, *, model: HeadDetectorModel, score_threshold: float):
        super().__init__()
        if not isinstance(model, HeadDetectorModel):
            raise ValueError(f"model={model!r} must be a HeadDetectorModel")
        self._model = model
        self._score_threshold = _check_score_threshold(score_threshold)
        self._image_port = self.DeclareAbstractInputPort(
            "depth_image_16u", AbstractValue.Make(ImageDepth16U())
        )
        self.DeclareAbstractOutputPort(
            "detections",
            lambda: AbstractValue.Make(np.zeros((0, 3))),
            self._CalcDetections,
            prerequisites_of_calc={self.input_port_ticket(self._image_port.get_index())},
        )

    def detect(self, depth_mm: np.ndarray) -> np.ndarray:
        """The detections of one frame at or above the score threshold (the output's
        computation, for callers that run frames without a Context)."""
        return self._model.detect(depth_mm, self._score_threshold)

    def _CalcDetections(self, context, output):
        image = self._image_port.Eval(context)
        depth = np.asarray(image.data)[:, :, 0]
        if depth.size == 0:
            output.set_value(np.zeros((0, 3)))
            return
        output.set_value(self.detect(depth))
