"""Would numba pay? The fused surrogate's heads in one compiled kernel, timed against ours.

numba is not a dependency of barrierless: this measured whether it should become one
(``pip install numba==0.68.1`` into the environment first; the script says so if it is
missing). ``SurrogateHeads.heads_of`` (the default cell's per-frame heads: projection into
five cameras, visibility, detection probability, noisy world positions) is rewritten as one
``numba.njit`` kernel over the same random draws (numpy's generator, as the real code). The
script first checks that on 500 random frames every frame has the same detections and the
values agree to 1e-9, then times ``heads_of`` alone and whole trials (the engine's, default
cell, 10 s, CPU seconds, the shipped and numba's heads alternating on the same cells).
Against the numpy ``heads_of`` of 1788385 the kernel gave a trial 1.12-1.15x; against the
Python floats that replaced it (bf4d646; the same arithmetic: values within 0) 0.99x, so
numba was not added (README, "numba is not added").

    python benchmarks/numba_surrogate.py [--trials 12]

``--paired RUN_DIR OUT`` instead reruns every trial of the verification run in RUN_DIR with the
numba heads into the run folder OUT (its ``run.json`` and ``scenario.yaml`` copied, results
appended to ``OUT/trials.jsonl`` a line at a time), for ``barrierless verify --compare RUN_DIR
OUT``; ``--part K --parts P`` runs the indices K, K + P, ... only, so that P processes share
the work (start them with the same OUT).
"""

import argparse
import json
import os
import pathlib
import shutil
import sys
import time

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - the measurement needs it
    sys.exit("numba is not installed: pip install numba==0.68.1 (not a barrierless dependency)")

from default_cell import built_spec

from barrierless.systems import fused_surrogate
from barrierless.systems.perception_surrogate import _DISC
from barrierless.verification import engine


@numba.njit(cache=False)
def _kernel(centres, truth, present, draws, noise, offsets, constants):
    """The heads of one frame-set (numba): per person and camera, projection, visibility,
    detection draw and noisy world head, as ``SurrogateHeads.heads_of`` computes them."""
    (R, p, K, size, border, vis_edges, border_edges, table, bias, chol) = constants[:10]
    head_radius, hb, hs, disc = constants[10:]
    n = centres.shape[0]
    C = R.shape[0]
    out = np.empty((n * C, 9))
    k = 0
    nv = vis_edges.shape[0] - 2
    nb = border_edges.shape[0] - 2
    for i in range(n):
        if not present[i]:
            continue
        for c in range(C):
            x = (
                R[c, 0, 0] * centres[i, 0]
                + R[c, 0, 1] * centres[i, 1]
                + R[c, 0, 2] * centres[i, 2]
                + p[c, 0]
            )
            y = (
                R[c, 1, 0] * centres[i, 0]
                + R[c, 1, 1] * centres[i, 1]
                + R[c, 1, 2] * centres[i, 2]
                + p[c, 1]
            )
            z = (
                R[c, 2, 0] * centres[i, 0]
                + R[c, 2, 1] * centres[i, 1]
                + R[c, 2, 2] * centres[i, 2]
                + p[c, 2]
            )
            if not z > 0:
                continue
            u = (K[c, 0, 0] * x + K[c, 0, 1] * y + K[c, 0, 2] * z) / z
            v = (K[c, 1, 0] * x + K[c, 1, 1] * y + K[c, 1, 2] * z) / z
            r = K[c, 0, 0] * head_radius / max(z, 1e-6)
            lo_u, lo_v = border[c, 0], border[c, 2]
            hi_u, hi_v = size[c, 0] - 1 - border[c, 1], size[c, 1] - 1 - border[c, 3]
            edge = min(u - lo_u, v - lo_v, hi_u - u, hi_v - v)
            edge = max(edge, 0.0)
            if u - r >= lo_u and v - r >= lo_v and u + r <= hi_u and v + r <= hi_v:
                vis = 1.0
            elif u + r < lo_u or u - r > hi_u or v + r < lo_v or v - r > hi_v:
                vis = 0.0
            else:
                cnt = 0
                for g in range(disc.shape[0]):
                    pu = u + r * disc[g, 0]
                    pv = v + r * disc[g, 1]
                    if pu >= lo_u and pu <= hi_u and pv >= lo_v and pv <= hi_v:
                        cnt += 1
                vis = cnt / disc.shape[0]
            if not vis > 0.0:
                continue
            a = np.searchsorted(vis_edges, vis, side="right") - 1
            b = np.searchsorted(border_edges, edge, side="right") - 1
            a = min(max(a, 0), nv)
            b = min(max(b, 0), nb)
            if not draws[i, c] < table[a, b]:
                continue
            for d in range(2):  # x, y
                error = chol[d, 0] * noise[i, c, 0] + chol[d, 1] * noise[i, c, 1]
                out[k, d] = truth[i, d] + bias[d] + error + offsets[i, d]
            out[k, 2] = truth[i, 2] + hb + hs * noise[i, c, 2]
            out[k, 3] = 1.0
            out[k, 4] = c
            out[k, 5] = u
            out[k, 6] = v
            out[k, 7] = 1.0
            out[k, 8] = 1.0
            k += 1
    return out[:k]


def heads_of_numba(self, truth, seed, frame):
    """SurrogateHeads.heads_of by the kernel (same draws; rows camera-major per person)."""
    truth = np.asarray(truth, dtype=float).reshape(self._n, 4)
    rng = self._frame_rng(seed, frame)  # the same generator as heads_of (systems/frame_rng.py)
    C = len(self._cameras)
    draws = rng.random((self._n, C))
    noise = rng.standard_normal((self._n, C, 3))
    present = truth[:, 3] > 0.5
    if not present.any():
        return np.zeros((0, 9))
    offsets = self._offsets(seed)
    if offsets is None:
        offsets = np.zeros((self._n, 2))
    centres = truth[:, :3].copy()
    centres[:, 2] -= self._head_radius
    if not hasattr(self, "_numba_constants"):
        ve, be, tab = self._stats._arrays
        self._numba_constants = (
            np.stack([c[1][:3, :3] for c in self._cameras]),  # R_CW
            np.stack([c[1][:3, 3] for c in self._cameras]),  # p_CW
            np.stack([c[0] for c in self._cameras]),  # K
            np.array([c[3] for c in self._cameras], float),  # (width, height)
            np.array([c[4] for c in self._cameras], float),  # border band
            np.asarray(ve, float),
            np.asarray(be, float),
            np.asarray(tab, float),
            np.asarray(self._bias, float),
            self._chol,
            self._head_radius,
            self._stats.height_bias_m,
            self._stats.height_sigma_m,
            _DISC,
        )
    return _kernel(
        centres, truth, present, draws, noise, np.asarray(offsets, float), self._numba_constants
    )


def _paired_run(run: pathlib.Path, out: pathlib.Path, *, part: int, parts: int) -> None:
    """Reruns the trials of ``run`` (indices part, part + parts, ...) with the numba heads."""
    spec = engine.load_run(run)
    indices = sorted(engine.read_results(run / engine.RESULTS_FILE))[part::parts]
    out.mkdir(parents=True, exist_ok=True)
    for name in (engine.RUN_FILE, "scenario.yaml"):
        if (run / name).exists() and not (out / name).exists():
            shutil.copy(run / name, out / name)
    done = set(engine.read_results(out / engine.RESULTS_FILE))
    fused_surrogate.SurrogateHeads.heads_of = heads_of_numba
    start = time.perf_counter()
    # One write per line with O_APPEND: parts running side by side do not interleave lines.
    results = os.open(out / engine.RESULTS_FILE, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        for index in indices:
            if index not in done:
                result = engine.run_trial(spec, index)
                os.write(results, (json.dumps(result) + "\n").encode())
    finally:
        os.close(results)
    print(f"{len(indices)} trials of {run} into {out} in {time.perf_counter() - start:.0f} s")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=12, help="trials of each (default 12)")
    parser.add_argument("--paired", nargs=2, metavar=("RUN_DIR", "OUT"), help="rerun a run")
    parser.add_argument("--part", type=int, default=0, help="with --paired: this part (0..P-1)")
    parser.add_argument("--parts", type=int, default=1, help="with --paired: parts (default 1)")
    args = parser.parse_args()
    if args.paired:
        if not 0 <= args.part < args.parts:
            parser.error(f"--part={args.part} must lie in 0..--parts-1 ({args.parts - 1})")
        _paired_run(*map(pathlib.Path, args.paired), part=args.part, parts=args.parts)
        return
    spec = built_spec(10.0)  # the cells built before the timing
    surrogate = engine.worker_cell(spec.scenario_yaml, slots=3).runner.cell.controller
    surrogate = surrogate.GetSubsystemByName("perception_surrogate")
    rng = np.random.default_rng(0)
    worst, rows = 0.0, 0
    for frame in range(500):
        truth = np.column_stack(
            [
                rng.uniform(-3, 3, 3),
                rng.uniform(-3, 3, 3),
                rng.uniform(1.4, 2.0, 3),
                (rng.random(3) < 0.8).astype(float),
            ]
        )
        a, b = surrogate.heads_of(truth, 5, frame), heads_of_numba(surrogate, truth, 5, frame)
        if a.shape != b.shape:
            sys.exit(f"frame {frame}: {len(a)} heads shipped, {len(b)} by numba")
        a, b = a[np.lexsort((a[:, 0], a[:, 4]))], b[np.lexsort((b[:, 0], b[:, 4]))]
        if len(a):
            worst, rows = max(worst, float(np.abs(a - b).max())), rows + len(a)
    if not worst < 1e-9:
        sys.exit(f"numba's heads differ from the shipped ones by {worst}")
    print(f"500 frames, {rows} heads: the same detections, values within {worst:.1e}")
    truth = np.array([[0.3, -1.0, 1.7, 1.0], [-0.8, 0.4, 1.8, 1.0], [1.0, 1.0, 1.6, 1.0]])
    shipped_heads = fused_surrogate.SurrogateHeads.heads_of
    for name, heads in (("shipped", shipped_heads), ("numba", heads_of_numba)):
        start = time.perf_counter()
        for frame in range(3000):
            heads(surrogate, truth, 5, frame)
        print(f"heads_of, three people: {name} {(time.perf_counter() - start) / 3000 * 1e6:.1f} us")
    seconds: dict[str, list[float]] = {"shipped": [], "numba": []}
    try:
        for i in range(args.trials):
            for name in ("shipped", "numba")[:: 1 if i % 2 else -1]:
                fused_surrogate.SurrogateHeads.heads_of = (
                    shipped_heads if name == "shipped" else heads_of_numba
                )
                start = time.process_time()
                engine.run_trial(spec, i)
                seconds[name].append(time.process_time() - start)
    finally:
        fused_surrogate.SurrogateHeads.heads_of = shipped_heads
        engine.forget_cells()
    for name, values in seconds.items():
        print(f"{name} {np.mean(values):.3f} s of CPU a 10 s trial")
    print(f"shipped / numba: {np.sum(seconds['shipped']) / np.sum(seconds['numba']):.3f}x")


if __name__ == "__main__":
    main()
