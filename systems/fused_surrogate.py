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

Randomness: frame-set k draws from ``SeedSequence([seed, k])``, the seed a numeric parameter
(``set_seed``), so a trial replays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context

from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.perception_surrogate import (
    PersonOffsets,
    SeededSystem,
    SurrogateStatistics,
    head_visibility,
)
from barrierless.systems.pinhole import camera_from_world, check_intrinsics
from barrierless.systems.world_tracker import HEAD_COLUMNS, CameraFootprint

# A frame-set's index from the time it is read (between its capture and the next one).
_FRAME_EPS = 1e-9


class _CameraGroup(NamedTuple):
    """Cameras of one image size and border band, stacked for one projection."""

    members: np.ndarray  # their indices among the cameras
    K_T: np.ndarray  # (m, 3, 3) intrinsics, transposed
    R_CW_T: np.ndarray  # (m, 3, 3) world-to-camera rotations, transposed
    p_CW: np.ndarray  # (m, 1, 3) world-to-camera translations
    fx: np.ndarray  # (m, 1) focal lengths, px
    X_CW: list  # their world-to-camera RigidTransforms (the depth's arithmetic)
    size: tuple[int, int]  # (width, height), px
    border: list  # [left, right, top, bottom] band without depth, px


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
        # Cameras of one image size and border band are projected and judged together (the
        # same arithmetic per camera as one at a time; tests/test_fused_surrogate.py).
        groups: dict = {}
        for c, (_, _, _, size, border) in enumerate(self._cameras):
            groups.setdefault((size, tuple(border)), []).append(c)
        self._groups = [
            _CameraGroup(
                members=np.array(members),
                K_T=np.stack([self._cameras[c][0].T for c in members]),
                R_CW_T=np.stack([self._cameras[c][1][:3, :3].T for c in members]),
                p_CW=np.stack([self._cameras[c][1][:3, 3] for c in members])[:, None, :],
                fx=np.array([self._cameras[c][0][0, 0] for c in members])[:, None],
                X_CW=[self._cameras[c][2] for c in members],
                size=size,
                border=list(border),
            )
            for (size, border), members in groups.items()
        ]
        self._head_radius = float(head_radius)
        self._period = float(period)
        self._capture_offset = float(capture_offset)
        self._bias = np.asarray(statistics.horizontal_bias_m, dtype=float)
        self._chol = np.linalg.cholesky(
            np.asarray(statistics.horizontal_covariance_m2) + 1e-18 * np.eye(2)
        )
        self._offsets = PersonOffsets(statistics, self._n)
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
        """The (M, 9) heads of frame-set ``frame`` for the true states (n, STATE_SIZE)."""
        truth = np.asarray(truth, dtype=float).reshape(self._n, STATE_SIZE)
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, frame])))
        draws = rng.random((self._n, len(self._cameras)))
        noise = rng.standard_normal((self._n, len(self._cameras), 3))
        present = truth[:, 3] > 0.5
        rows = []
        if not present.any():
            return np.zeros((0, len(HEAD_COLUMNS)))
        offsets = self._offsets(seed)
        centres = truth[:, :3].copy()  # head centres: a head radius below the head's top
        centres[:, 2] -= self._head_radius
        num_cameras = len(self._cameras)
        uv = np.empty((num_cameras, self._n, 2))
        seen = np.zeros((num_cameras, self._n), dtype=bool)
        for g in self._groups:
            # project_with per camera, stacked: p_C = p_W R_CW^T + p_CW, then K and the divide.
            p_C = centres[None] @ g.R_CW_T + g.p_CW
            z = p_C[:, :, 2, None]
            uv_group = np.divide(
                (p_C @ g.K_T)[:, :, :2],
                z,
                out=np.full((len(g.members), self._n, 2), np.nan),
                where=z > 0,
            )
            # The depth as Drake's X_CW gives it (its arithmetic, not numpy's).
            depth = np.array([X_CW.multiply(centres.T)[2] for X_CW in g.X_CW])
            radius_px = g.fx * self._head_radius / np.maximum(depth, 1e-6)
            visible, edge = head_visibility(
                uv_group.reshape(-1, 2),
                radius_px.reshape(-1),
                width=g.size[0],
                height=g.size[1],
                border_px=g.border,
            )
            visible = np.where(depth.reshape(-1) > 0, visible, 0.0)
            probability = self._stats.probability(visible, edge).reshape(len(g.members), self._n)
            seen[g.members] = present & (draws.T[g.members] < probability)
            uv[g.members] = uv_group
        for c, i in np.argwhere(seen).tolist():
            xy = truth[i, :2] + self._bias + self._chol @ noise[i, c, :2]
            if offsets is not None:
                xy = xy + offsets[i]
            crown = (
                truth[i, 2]
                + self._stats.height_bias_m
                + self._stats.height_sigma_m * noise[i, c, 2]
            )
            rows.append([xy[0], xy[1], crown, 1.0, float(c), uv[c, i, 0], uv[c, i, 1], 1.0, 1.0])
        return np.array(rows, dtype=float).reshape(-1, len(HEAD_COLUMNS))

    def _CalcHeads(self, context: Context, output: AbstractValue) -> None:
        output.set_value(
            self.heads_of(
                self._true_port.Eval(context),
                self.get_seed(context),
                self.frame_index(context.get_time()),
            )
        )
