"""Reports of a run: summary.json, plots, the raw log and the scenario as run."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from barrierless.scenario_loading import scenario_to_yaml
from barrierless.verification.metrics import summarize


def _json_ready(value):
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no inf / nan; null means "no value" (e.g. nobody came close)
    if isinstance(value, np.floating | np.integer):
        return _json_ready(value.item())
    return value


def plot_separation(log, path: pathlib.Path) -> None:
    """Horizontal base distance of every operator and the true least separation vs time."""
    import matplotlib

    matplotlib.use("Agg")  # only inside the function: no import-time side effect
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    S_a, S_b = log.ssm.S_a_m, log.ssm.S_b_m
    top = max(
        3.0,
        float(np.nanmax(np.where(np.isfinite(log.distances), log.distances, 0))) + 0.2
        if log.distances.size
        else 3.0,
    )
    ax.axhspan(0, S_a, color="#d9181833", lw=0)
    ax.axhspan(S_a, S_b, color="#f2c81933", lw=0)
    ax.axhspan(S_b, top, color="#1ab23333", lw=0)
    ax.axhline(S_a, color="#d91818", ls="--", lw=1, label=f"S_a = {S_a * 1000:.1f} mm")
    ax.axhline(S_b, color="#c9a010", ls="--", lw=1, label=f"S_b = {S_b * 1000:.1f} mm")
    for i, name in enumerate(log.operator_names):
        ax.plot(log.times, log.distances[:, i], lw=1.5, label=f"{name}: base distance (seen)")
    sep = np.where(np.isfinite(log.separation), log.separation, np.nan)
    ax.plot(log.times, sep, color="k", lw=1.2, label="least operator-robot distance (true)")
    ax.set_ylim(min(0.0, float(np.nanmin(sep)) if np.isfinite(sep).any() else 0.0), top)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title(f"Separation - {log.scenario_name or 'scenario'} (min {log.min_separation:.3f} m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_speed_scale(log, path: pathlib.Path) -> None:
    """Commanded and actual speed scale vs time, stops shaded."""
    import matplotlib

    matplotlib.use("Agg")  # only inside the function: no import-time side effect
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.5))
    stop = log.protective_stop > 0.5
    ax.fill_between(
        log.times,
        0,
        1.05,
        where=stop,
        color="#d9181833",
        lw=0,
        step="post",
        label="category-2 stop requested",
    )
    ax.step(log.times, log.speed_scale, where="post", lw=1.2, label="commanded")
    ax.plot(log.times, log.path_speed, lw=1.5, label="actual path speed")
    ax.set_ylim(-0.02, 1.08)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed scale")
    ax.set_title("Robot speed scale")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(log, out_dir: pathlib.Path, *, meshcat=None, warning: str = "") -> dict:
    """Writes summary.json, separation.png, speed_scale.png, log.npz, scenario.yaml and, with a
    Meshcat that recorded the run, replay.html into out_dir.

    A ``warning`` (e.g. that the cell ran with blind regions) becomes the summary's first entry.

    Returns:
        The summary dict.
    """
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarize(log)
    if warning:
        summary = {"warning": warning, **summary}
    (out_dir / "scenario.yaml").write_text(scenario_to_yaml(log.scenario))
    np.savez_compressed(out_dir / "log.npz", **log.arrays())
    plot_separation(log, out_dir / "separation.png")
    plot_speed_scale(log, out_dir / "speed_scale.png")
    if meshcat is not None:
        (out_dir / "replay.html").write_text(meshcat.StaticHtml())
    # summary.json last: its presence says the report is complete.
    (out_dir / "summary.json").write_text(json.dumps(_json_ready(summary), indent=2) + "\n")
    return summary
