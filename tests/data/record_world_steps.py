"""Records the world tracker's steps for ``tests/test_world_tracker_lock.py``.

    python tests/data/record_world_steps.py [--out tests/data/world_steps.npz]

Two kinds of sequences, each with the cell geometry and settings it ran with:

- ``trial``: the heads the fused surrogate gave ``world_step`` in verification trials of the
  default (five-camera) and the six-camera cell (``engine.run_trial``, seed 0, 10 s);
- ``synthetic``: people walking in and out of the two-camera cell of
  ``tests/test_world_tracker.py`` with missed heads, heads without depth, heads that are not
  head-shaped and heads nobody wears (false detections), so the lost-track rule, holding,
  reviving and the edge test all run.

For every step it keeps what ``world_step`` returned: the reported tracks
(``reported_world_tracks``), the slot ids, and per live track its id, hits,
time_since_update, head_hits, entered, dormant, mean and covariance. First recorded at 1788385
(filterpy's Kalman steps, numpy's fusion); re-recorded when a track lost outside the protective
area came to be kept dormant instead of deleted: against the 1788385 recording, the heads the
same (the trials' pixel columns u, v within 1e-13 px), the reported tracks and the slots of all
2700 steps the same, every other live track the same, and 801 dormant rows more. The lock
holds later implementations of the same arithmetic to it.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from barrierless.scenario import WorldTrackerConfig
from barrierless.scenario_loading import load_scenario
from barrierless.systems import covered_area, world_tracker
from barrierless.verification import engine

DT = 1.0 / 30
K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
TRIAL_CELLS = {"two_operators": 3, "six_camera_cell": 2}
SYNTHETIC_SEQUENCES = 4
STEPS = 300


def _two_camera_cell() -> covered_area.CellGeometry:
    footprints = tuple(
        covered_area.CameraFootprint(
            K=K,
            X_WC=RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.0, y, 3.45]),
            width=640,
            height=480,
            border_px=(8, 8, 4, 4),
        )
        for y in (-0.6, 0.6)
    )
    return covered_area.CellGeometry(
        p_WBase_xy=np.zeros(2),
        protective_radius=1.55,
        human_speed=1.6,
        head_radius=0.11,
        footprints=footprints,
    )


def synthetic_heads(seed: int, steps: int = STEPS) -> list[np.ndarray]:
    """Heads of people walking through the two-camera cell, with every kind of bad read."""
    rng = np.random.default_rng(seed)
    people = []
    frames = []
    for _ in range(steps):
        if len(people) < 3 and rng.random() < 0.02:
            bearing = rng.uniform(0, 2 * np.pi)
            start = 1.9 * np.array([np.cos(bearing), np.sin(bearing)])
            velocity = -start / np.linalg.norm(start) * rng.uniform(0.3, 1.6)
            people.append([start, velocity, rng.uniform(1.5, 1.95), rng.integers(150, 400), 0])
        heads = []
        for person in people:
            person[0] = person[0] + person[1] * DT + rng.normal(0, 0.01, 2)
            person[3] -= 1
            if rng.random() < 0.02:
                person[1] = rng.normal(0, 0.8, 2)  # a turn
            if person[4] == 0 and rng.random() < 0.01:
                person[4] = rng.integers(5, 90)  # hidden from every camera (held, revived)
            if person[4] > 0:
                person[4] -= 1
                continue
            for camera in (0, 1):
                if rng.random() < 0.25:
                    continue  # missed by this camera
                xy = person[0] + rng.normal(0, 0.02, 2)
                measured = rng.random() > 0.1
                shaped = measured and rng.random() > 0.15
                height = person[2] + rng.normal(0, 0.01)
                score = rng.uniform(0.5, 1.0)
                heads.append([*xy, height, float(measured), camera, 320.0, 240.0, score, shaped])
        people = [p for p in people if p[3] > 0 and np.linalg.norm(p[0]) < 2.5]
        if rng.random() < 0.03:  # a head nobody wears: a raised hand, a box
            xy = rng.uniform(-1.2, 1.2, 2)
            heads.append([*xy, 1.6, 1.0, float(rng.integers(2)), 320.0, 240.0, 0.6, 0.0])
        frames.append(np.array(heads, dtype=float).reshape(-1, len(world_tracker.HEAD_COLUMNS)))
    return frames


def _trial_sequences() -> list[tuple[str, list, world_tracker.WorldTrackerState, tuple]]:
    """(name, heads per step, initial state, (config, cell)) of engine trials."""
    sequences = []
    real = world_tracker.world_step
    for name, trials in TRIAL_CELLS.items():
        spec = engine.RunSpec.from_scenario(
            load_scenario(name, scenario_text="{perception: surrogate, station: {arm: kinematic}}"),
            seed=0,
            duration=10.0,
        )
        for index in range(trials):
            calls = []

            def recording(state, heads, dt, config, cell, start_score=0.0, calls=calls):
                # The surrogate chain runs without low-score continuation (start_score 0).
                assert start_score == 0.0, start_score
                calls.append((state, np.array(heads, dtype=float), dt, config, cell))
                return real(state, heads, dt, config, cell)

            world_tracker.world_step = recording
            try:
                engine.run_trial(spec, index)
            finally:
                world_tracker.world_step = real
            assert not calls[0][0].tracks and calls[0][0].next_id == 0  # the trial's reset
            sequences.append(
                (f"{name}/{index}", [c[1] for c in calls], calls[0][0], (calls[0][3], calls[0][4]))
            )
            assert all(c[2] == calls[0][2] for c in calls)
        engine.forget_cells()
    return sequences


def _pack(arrays: list[np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray]:
    counts = np.array([len(a) for a in arrays], dtype=np.int64)
    rows = [np.asarray(a, dtype=float).reshape(-1, width) for a in arrays]
    return np.concatenate(rows) if rows else np.zeros((0, width)), counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    here = pathlib.Path(__file__).parent
    parser.add_argument("--out", type=pathlib.Path, default=here / "world_steps.npz")
    args = parser.parse_args()
    sequences = _trial_sequences()
    for seed in range(SYNTHETIC_SEQUENCES):
        slots = np.full(4, world_tracker.EMPTY_SLOT, np.int64)
        state = world_tracker.WorldTrackerState(slot_ids=slots)
        sequences.append(
            (f"synthetic/{seed}", synthetic_heads(seed), state, (WorldTrackerConfig(), None))
        )
    data: dict[str, np.ndarray] = {"names": np.array([s[0] for s in sequences])}
    for n, (name, heads, state, (config, cell)) in enumerate(sequences):
        cell = cell or _two_camera_cell()
        tracks, internals, slots = [], [], []
        for frame in heads:
            state = world_tracker.world_step(state, frame, DT, config, cell)
            tracks.append(world_tracker.reported_world_tracks(state, config, cell))
            slots.append(state.slot_ids.copy())
            internals.append(
                [
                    [t.id, t.hits, t.time_since_update, t.head_hits, float(t.entered)]
                    + [float(t.dormant)]
                    + list(t.mean)
                    + list(np.asarray(t.covariance).ravel())
                    for t in state.tracks
                ]
            )
        key = f"s{n}_"
        data[key + "heads"], data[key + "heads_counts"] = _pack(heads, 9)
        data[key + "tracks"], data[key + "tracks_counts"] = _pack(tracks, 8)
        data[key + "internals"], data[key + "internals_counts"] = _pack(internals, 26)
        data[key + "slots"] = np.array(slots)
        data[key + "initial_slots"] = np.asarray(sequences[n][2].slot_ids)
        data[key + "config"] = np.array(
            [getattr(config, f.name) for f in dataclasses.fields(WorldTrackerConfig)], dtype=float
        )
        data[key + "cell"] = np.concatenate(
            [cell.p_WBase_xy, [cell.protective_radius, cell.human_speed, cell.head_radius]]
        )
        data[key + "footprints"] = np.array(
            [
                np.concatenate(
                    [
                        np.asarray(f.K).ravel(),
                        f.X_WC.GetAsMatrix4().ravel(),
                        [f.width, f.height],
                        f.border_px,
                    ]
                )
                for f in cell.footprints
            ]
        )
        print(f"{name}: {len(heads)} steps, {sum(len(h) for h in heads)} heads")
    np.savez_compressed(args.out, **data)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
