"""The perception surrogate of a cell with several cameras: world heads for the real tracker.

The fused chain (:mod:`barrierless.diagrams.fused_perception`) renders every camera, detects,
filters and locates heads in the world, and one :class:`~barrierless.systems.world_tracker.
WorldTracker` makes tracks of them (fusion, hand-overs, the lost-track rule). Its surrogate
replaces only what costs: :class:`SurrogateHeads` draws, from the true operator states, the world
heads the locator would give, and the *same* WorldTracker tracks them. So fusion, identities,
holding a lost person and the edge rule are the real code's, not a model of it.

Per frame-set and per camera, with the one-camera statistics of ``fit-surrogate``
(:class:`~barrierless.systems.perception_surrogate.SurrogateStatistics`):

- a head is detected by a camera with the probability its visibility in *that* camera's image
  gives (the share of its disc inside the valid depth area, its distance from that area's
  edge); out of a camera's view, never. Draws are independent per camera; occlusion is not
  modelled (as in the one-camera surrogate);
- each detection is a head at the true position plus the fitted horizontal bias, the
  person's constant offset (where the statistics have one; the same for every camera) and a
  Gaussian error drawn per camera and frame-set, and the true crown height plus the fitted
  height bias and error; the world tracker averages the cameras that see one person, as it
  averages the locator's.

Randomness: frame-set k draws from ``SeedSequence([seed, k])``'s PCG64 generator (built bit for
bit by `barrierless.systems.frame_rng.FrameGenerators`, a fraction of numpy's cost), the seed a
numeric parameter (``set_seed``), so a trial replays.

Arithmetic: a frame-set is a few people in a few cameras, so :meth:`SurrogateHeads.heads_of`
projects, judges and draws on Python floats, person by person and camera by camera (numpy's
per-call costs were most of its time); tests/test_fused_surrogate.py holds it to the
per-camera numpy computation it replaced (the same detections, values to 1e-12).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context

from barrierless.systems.covered_area import CameraFootprint
from barrierless.systems.frame_rng import FrameGenerators
from barrierless.systems.head_fusion import HEAD_COLUMNS
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.perception_surrogate import (
    PersonOffsets,
    SeededSystem,
    SurrogateStatistics,
    head_visibility_of,
)
from barrierless.systems.pinhole import camera_from_world, check_intrinsics

# A frame-set's index from the time it is read (between its capture and the next one).
_FRAME_EPS = 1e-9


class _Camera(NamedTuple):
    """One camera's projection and valid depth area, as floats."""

    R_CW: tuple  # world-to-camera rotation, rows
    p_CW: tuple  # world-to-camera translation
    K: tuple  # the intrinsics' first two rows
    fx: float  # px
    bounds: tuple  # the valid depth area [lo_u, lo_v, hi_u, hi_v], px (inclusive)


class SurrogateHeads(SeededSystem):
    """World heads as the fused chain's locator gives them, drawn from the truth.

    .. pydrake_system::
        name: SurrogateHeads
        input_ports:
        - true_states
        output_ports:
        - heads

    ``true_states``: STATE_SIZE per true operator (x, y, head-top height, present), held from
    the latest capture. ``heads``: (M, 9) :data:`HEAD_COLUMNS` rows of the frame-set captured
    last (``camera`` the camera's index, ``u, v`` the true head centre's pixel, ``score`` 1).
    The output is a function of the input, the time (which frame-set) and the seed: it holds
    no state, so a tracker that updates at any instant between two captures reads the heads of
    the earlier one.
    """

    def __init__(
        self,
        *,
        statistics: SurrogateStatistics,
        num_operators: int,
        cameras: list[CameraFootprint],
        head_radius: float,
        period: float,
        capture_offset: float,
        seed: int = 0,
    ):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period={period!r} must be > 0")
        if not cameras:
            raise ValueError("cameras is empty: the fused surrogate needs at least one")
        if not head_radius > 0:
            raise ValueError(f"head_radius={head_radius!r} must be > 0")
        self._stats = statistics
        self._n = int(num_operators)
        self._cameras = [
            (
                check_intrinsics(c.K),
                camera_from_world(c.X_WC),
                c.X_WC.inverse(),
                (int(c.width), int(c.height)),
                list(c.border_px),
            )
            for c in cameras
        ]
        self._floats = []
        for K, T_CW, _, (width, height), (left, right, top, bottom) in self._cameras:
            bounds = (float(left), float(top), float(width - 1 - right), float(height - 1 - bottom))
            self._floats.append(
                _Camera(
                    R_CW=tuple(map(tuple, T_CW[:3, :3].tolist())),
                    p_CW=tuple(T_CW[:3, 3].tolist()),
                    K=tuple(map(tuple, K[:2].tolist())),
                    fx=float(K[0, 0]),
                    bounds=bounds,
                )
            )
        self._head_radius = float(head_radius)
        self._period = float(period)
        self._capture_offset = float(capture_offset)
        self._bias = np.asarray(statistics.horizontal_bias_m, dtype=float)
        self._chol = np.linalg.cholesky(
            np.asarray(statistics.horizontal_covariance_m2) + 1e-18 * np.eye(2)
        )
        self._bias_floats = tuple(self._bias.tolist())
        self._chol_floats = tuple(map(tuple, self._chol.tolist()))
        self._offsets = PersonOffsets(statistics, self._n)
        self._frame_rng = FrameGenerators()
        self._true_port = self.DeclareVectorInputPort("true_states", STATE_SIZE * self._n)
        self._declare_seed(seed)
        self.DeclareAbstractOutputPort(
            "heads", lambda: AbstractValue.Make(np.zeros((0, len(HEAD_COLUMNS)))), self._CalcHeads
        )

    @property
    def num_cameras(self) -> int:
        return len(self._cameras)

    def frame_index(self, t: float) -> int:
        """The frame-set captured last at time t (0 before the first capture)."""
        return max(int(np.floor((t - self._capture_offset) / self._period + _FRAME_EPS)), 0)

    def heads_of(self, truth: np.ndarray, seed: int, frame: int) -> np.ndarray:
        """The (M, 9) heads of frame-set ``frame`` for the true states (n, STATE_SIZE), camera
        by camera and, within a camera, person by person."""
        truth = np.asarray(truth, dtype=float).reshape(self._n, STATE_SIZE).tolist()
        rng = self._frame_rng(seed, frame)  # SeedSequence([seed, frame])'s generator
        draws = rng.random((self._n, len(self._cameras))).tolist()
        noise = rng.standard_normal((self._n, len(self._cameras), 3)).tolist()
        people = [
            (i, x, y, top, top - self._head_radius)
            for i, (x, y, top, present) in enumerate(truth)
            if present > 0.5
        ]
        if not people:
            return np.zeros((0, len(HEAD_COLUMNS)))
        offsets = self._offsets(seed)
        offsets = None if offsets is None else offsets.tolist()
        (b0, b1), ((c00, c01), (c10, c11)) = self._bias_floats, self._chol_floats
        height_bias, height_sigma = self._stats.height_bias_m, self._stats.height_sigma_m
        candidates = []  # (camera, person, u, v) of heads in front of a camera
        visibility, borders = [], []
        for c, camera in enumerate(self._floats):
            (r0, r1, r2), (p0, p1, p2) = camera.R_CW, camera.p_CW
            (k00, k01, k02), (k10, k11, k12) = camera.K
            for i, x, y, _, z in people:
                # p_C = R_CW p_W + p_CW, then K and the divide (in front of the camera only).
                x_c = r0[0] * x + r0[1] * y + r0[2] * z + p0
                y_c = r1[0] * x + r1[1] * y + r1[2] * z + p1
                z_c = r2[0] * x + r2[1] * y + r2[2] * z + p2
                if not z_c > 0:
                    continue  # behind the camera: never seen
                u = (k00 * x_c + k01 * y_c + k02 * z_c) / z_c
                v = (k10 * x_c + k11 * y_c + k12 * z_c) / z_c
                radius_px = camera.fx * self._head_radius / max(z_c, 1e-6)
                visible, border = head_visibility_of(u, v, radius_px, camera.bounds)
                candidates.append((c, i, u, v))
                visibility.append(visible)
                borders.append(border)
        probabilities = self._stats.probability_of(visibility, borders)
        rows = []
        for (c, i, u, v), probability in zip(candidates, probabilities, strict=True):
            if not draws[i][c] < probability:
                continue
            n0, n1, n2 = noise[i][c]
            # truth + bias + chol @ noise (+ the person's offset), as numpy summed it.
            x = truth[i][0] + b0 + (c00 * n0 + c01 * n1)
            y = truth[i][1] + b1 + (c10 * n0 + c11 * n1)
            if offsets is not None:
                x, y = x + offsets[i][0], y + offsets[i][1]
            crown = truth[i][2] + height_bias + height_sigma * n2
            rows.append([x, y, crown, 1.0, float(c), u, v, 1.0, 1.0])
        return np.array(rows, dtype=float).reshape(-1, len(HEAD_COLUMNS))

    def _CalcHeads(self, context: Context, output: AbstractValue) -> None:
        output.set_value(
            self.heads_of(
                self._true_port.Eval(context),
                self.get_seed(context),
                self.frame_index(context.get_time()),
            )
        )
