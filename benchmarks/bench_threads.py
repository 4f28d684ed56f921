"""The CNN detector's latency per 640 x 480 frame by torch thread count, with and without a
competing process on the machine.

Frames from the scene generator (`generate_frames`); per setting, the median and 95th-percentile
milliseconds of `HeadDetectorModel.detect` over the frames, repeated. "+ busy loop" runs one
competing process (a Python busy loop, bounded in time) beside the measurement; the machine's
other load is whatever it is (say so when reporting). Settings run interleaved, so a change in
the machine's other load hits them alike.

    .venv/bin/python benchmarks/bench_threads.py [--repeats 3] [--frames 20]
"""

import argparse
import os
import subprocess
import sys
import time

import numpy as np
import torch

from barrierless.learning.frames import generate_frames
from barrierless.systems.head_detector import HeadDetectorModel

BUSY_LOOP = "import time\nend = time.time() + {seconds}\nwhile time.time() < end:\n    pass\n"


def time_detector(model, frames, threads: int) -> list[float]:
    torch.set_num_threads(threads)
    model.detect(frames[0], 0.5)  # warm the thread pool
    seconds = []
    for depth in frames:
        t0 = time.perf_counter()
        model.detect(depth, 0.5)
        seconds.append(time.perf_counter() - t0)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    default = torch.get_num_threads()
    frames = list(generate_frames(num_frames=args.frames, seed=777).depth_mm)
    model = HeadDetectorModel.load("package://barrierless/head_detector.pt")
    settings = sorted({default, 1, 2})
    results = {(t, busy): [] for t in settings for busy in (False, True)}
    for _ in range(args.repeats):
        for busy in (False, True):
            loop = None
            if busy:
                code = BUSY_LOOP.format(seconds=120)
                loop = subprocess.Popen([sys.executable, "-c", code])
                time.sleep(0.5)
            try:
                for threads in settings:
                    results[threads, busy] += time_detector(model, frames, threads)
            finally:
                if loop is not None:
                    loop.kill()
                    loop.wait()
    load = os.getloadavg()[0]
    print(
        f"{os.cpu_count()} cores, torch default {default} threads, load average {load:.1f} "
        "at the end (other processes included)"
    )
    print("| torch threads | as the machine is: median / p95 ms | + one busy loop |")
    print("|---|---|---|")
    for threads in settings:
        cells = []
        for busy in (False, True):
            ms = 1000 * np.asarray(results[threads, busy])
            cells.append(f"{np.median(ms):.1f} / {np.percentile(ms, 95):.1f}")
        label = f"{threads}" + (" (torch's default)" if threads == default else "")
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
