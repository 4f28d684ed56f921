"""Which part of the protective area the cameras see, at every head height that matters.

A head is *covered* at a floor point and a head-top height when some camera sees its whole head
disc: every sample of the disc projects inside the image's valid depth area (the band without
depth at the border excluded), the head lies within the depth range, and nothing of the static
cell (table, floor clutter, the robot at rest in its routine's start pose) stands in front of
it. The static cell is rendered by the station's own camera (perfect depth, no operators), so
occlusion is exactly what the renderer sees.

The *protective area* is the disc around the robot base from which a person walking at v_h
reaches the robot's reach envelope within the system's response time, and at least the S_b
disc: radius max(S_b, reach + C + v_h (T_r + T_s + one camera period + processing latency)).
Anything blind inside it is a hole in the safety function: an empty cell runs at full speed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np
from pydrake.geometry import Box
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import Context

from barrierless.diagrams.safety_controller import robot_model
from barrierless.diagrams.station import make_station
from barrierless.guards import distance_to_segments, guard_segments
from barrierless.models import GRIPPER_MODEL_NAME, UR3_MODEL_NAME, make_cell_plant
from barrierless.scenario import Scenario, protective_radius, scenario_ssm, scene_cameras
from barrierless.systems.pinhole import project_points

# Samples of the head disc, as shares of its projected radius: the centre and two rings.
_RING = np.array([[math.cos(a), math.sin(a)] for a in np.linspace(0, 2 * math.pi, 12, False)])
_DISC_SAMPLES = np.concatenate([[[0.0, 0.0]], 0.5 * _RING, 0.95 * _RING])
# Static geometry counts as in front of a head when it is nearer than the head's front by this.
_OCCLUSION_MARGIN_M = 0.01


@dataclasses.dataclass
class CameraView:
    """What one camera needs for the coverage check."""

    name: str
    K: np.ndarray
    X_WC: object
    static_depth_m: np.ndarray  # (height, width) perfect depth of the empty cell, inf = none
    border_px: tuple[int, int, int, int]
    depth_range_m: tuple[float, float]


@dataclasses.dataclass
class CoverageResult:
    """Coverage of the protective area on a floor grid, per head height and per camera.

    Attributes:
        heights_m: head-top heights checked (H,).
        xs_m, ys_m: the grid's x and y coordinates (nx,), (ny,), world frame.
        inside: (ny, nx) grid points inside the protective area.
        covered: (H, ny, nx) some camera sees the whole head disc.
        per_camera: camera name -> (H, ny, nx) that camera sees it.
        radius_m: the protective area's radius.
        p_WBase_xy: the robot base, world frame.
        S_a_m, S_b_m: the zone boundaries.
        reachable: (ny, nx) grid points a person can walk to from outside the protective area
            without crossing a guard or the cell's furniture.
        guards: the scenario's guards.
    """

    heights_m: np.ndarray
    xs_m: np.ndarray
    ys_m: np.ndarray
    inside: np.ndarray
    covered: np.ndarray
    per_camera: dict
    radius_m: float
    p_WBase_xy: np.ndarray
    S_a_m: float
    S_b_m: float
    reachable: np.ndarray | None = None
    guards: list = dataclasses.field(default_factory=list)

    def covered_fraction(self) -> np.ndarray:
        """(H,) share of the protective area covered at each height."""
        n = self.inside.sum()
        return np.array([(c & self.inside).sum() / n for c in self.covered])

    def covered_fraction_reachable(self) -> np.ndarray:
        """(H,) share of the protective area people can reach (the table and what guards close
        off left out) that is covered at each height."""
        reachable = self.inside if self.reachable is None else self.inside & self.reachable
        n = max(int(reachable.sum()), 1)
        return np.array([(c & reachable).sum() / n for c in self.covered])

    def blind(self) -> np.ndarray:
        """(H, ny, nx) points of the protective area that no camera covers."""
        return self.inside[None] & ~self.covered

    def holes(self) -> np.ndarray:
        """(H, ny, nx) blind points a person can reach: holes in the safety function."""
        reachable = np.ones_like(self.inside) if self.reachable is None else self.reachable
        return self.blind() & reachable[None]


def camera_views(scenario: Scenario) -> list[CameraView]:
    """Renders each camera's perfect depth of the empty cell, the arm at its routine's start."""
    # The dynamic arm's plant carries the arm's pose to the renderer (the kinematic arm's is
    # posed by its own source): the coverage is the cell's, whichever arm model runs it.
    empty = dataclasses.replace(
        scenario,
        operators=[],
        perception="rendered",
        station=dataclasses.replace(scenario.station, arm="dynamic"),
    )
    model = robot_model(empty)
    station = make_station(empty)
    context = station.CreateDefaultContext()
    plant = station.GetSubsystemByName("plant")
    plant.SetPositions(
        plant.GetMyMutableContextFromRoot(context),
        plant.GetModelInstanceByName(UR3_MODEL_NAME),
        model.q_waypoints[0],
    )
    views = []
    for entry in scene_cameras(empty):
        camera = entry.config
        sensor = station.GetSubsystemByName(camera.name)
        sensor_context: Context = sensor.GetMyContextFromRoot(context)
        depth = np.array(sensor.depth_image_32F_output_port().Eval(sensor_context).data)[:, :, 0]
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.inf)
        K, X_WC = model.camera_poses[camera.name]
        noise = entry.depth_noise
        views.append(
            CameraView(
                name=camera.name,
                K=K,
                X_WC=X_WC,
                static_depth_m=depth,
                border_px=tuple(int(b) for b in noise.border_px),
                depth_range_m=(noise.min_range, noise.max_range),
            )
        )
    return views


def straight_down_camera_lower_bound(scenario: Scenario, *, head_height_m: float) -> int:
    """The fewest cameras like the scenario's first, looking straight down from its height, that
    can see every point of the protective area's boundary circle with the whole head disc.

    Such a camera sees whole heads of that height in a rectangle (the valid depth area less the
    head disc's outermost samples, at the head centre's depth); a rectangle covers an arc of the
    circle of radius R no longer than its diagonal's chord, 2 asin(diagonal / 2R). The boundary
    is reachable in a cell without guards, so fewer cameras leave part of it blind.

    Args:
        scenario: the cell (its first camera's intrinsics, border band and height).
        head_height_m: the head-top height, m.

    Returns:
        The bound (1 if one camera's rectangle can hold the whole circle's arc).
    """
    entry = scene_cameras(scenario)[0]
    camera = entry.config
    centre_depth = float(camera.X_PB.translation[2]) - (
        head_height_m - scenario.perception_config.head_radius
    )
    focal = float(camera.focal_x())
    ring = float(np.abs(_DISC_SAMPLES).max())  # the outermost samples' share of the radius
    radius_px = ring * focal * scenario.perception_config.head_radius / centre_depth
    left, right, top, bottom = entry.depth_noise.border_px
    width_m = (camera.width - 1 - left - right - 2 * radius_px) * centre_depth / focal
    height_m = (camera.height - 1 - top - bottom - 2 * radius_px) * centre_depth / focal
    half_diagonal = 0.5 * math.hypot(width_m, height_m)
    radius = protective_radius(scenario)
    if half_diagonal >= radius:
        return 1
    return math.ceil(2 * math.pi / (2 * math.asin(half_diagonal / radius)) - 1e-9)


def sees_whole_head(view: CameraView, centres_W: np.ndarray, head_radius: float) -> np.ndarray:
    """(N,) whether the camera sees every sample of each head disc (centres (N, 3), world)."""
    centres_W = np.asarray(centres_W, dtype=float).reshape(-1, 3)
    uv = project_points(view.K, view.X_WC, centres_W)
    depth = view.X_WC.inverse().multiply(centres_W.T)[2]
    radius_px = view.K[0, 0] * head_radius / np.maximum(depth, 1e-6)
    samples = uv[:, None, :] + radius_px[:, None, None] * _DISC_SAMPLES[None]
    height, width = view.static_depth_m.shape
    left, right, top, bottom = view.border_px
    inside = (
        (samples[..., 0] >= left)
        & (samples[..., 0] <= width - 1 - right)
        & (samples[..., 1] >= top)
        & (samples[..., 1] <= height - 1 - bottom)
    )
    cols = np.clip(np.rint(samples[..., 0]).astype(int), 0, width - 1)
    rows = np.clip(np.rint(samples[..., 1]).astype(int), 0, height - 1)
    static = view.static_depth_m[rows, cols]
    front = (depth - head_radius)[:, None]
    unoccluded = static >= front - _OCCLUSION_MARGIN_M
    lo, hi = view.depth_range_m
    in_range = (depth - head_radius >= lo) & (depth + head_radius <= hi)
    return in_range & np.all(inside & unoccluded, axis=1)


def furniture_footprints(scenario: Scenario) -> list[tuple[np.ndarray, np.ndarray]]:
    """Floor rectangles (min xy, max xy) of the cell's fixed bodies (the table), from the model.

    Every collision box below 2 m of a body welded to the world that is neither the floor nor
    the robot: nobody walks through the table.
    """
    _, plant, scene_graph = make_cell_plant(directives_url=scenario.directives_file)
    context = plant.CreateDefaultContext()
    inspector = scene_graph.model_inspector()
    robot = {plant.GetModelInstanceByName(n) for n in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME)}
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    footprints = []
    for index in range(1, plant.num_bodies()):  # 0 is the world
        body = plant.get_body(BodyIndex(index))
        if body.model_instance() in robot or "floor" in body.name():
            continue
        if not plant.IsAnchored(body):
            continue
        X_WB = plant.EvalBodyPoseInWorld(context, body)
        for geometry_id in plant.GetCollisionGeometriesForBody(body):
            shape = inspector.GetShape(geometry_id)
            if not isinstance(shape, Box):
                continue
            half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
            X_WG = X_WB @ inspector.GetPoseInFrame(geometry_id)
            p_W = X_WG.multiply((corners * half).T).T
            if p_W[:, 2].min() > 2.0:  # above every head: no obstacle to walking
                continue
            footprints.append((p_W[:, :2].min(axis=0), p_W[:, :2].max(axis=0)))
    return footprints


def reachable_mask(xs: np.ndarray, ys: np.ndarray, *, scenario: Scenario, footprints) -> np.ndarray:
    """Grid points where a head's centre can be, walking in from the grid's border (the open
    world) without crossing a guard or the furniture."""
    from scipy import ndimage  # deferred: only the coverage check labels regions

    X, Y = np.meshgrid(xs, ys)
    points = np.column_stack([X.ravel(), Y.ravel()])
    step = float(xs[1] - xs[0])
    blocked = np.zeros(len(points), dtype=bool)
    # A head's centre keeps at least its radius from a wall (and the band is wider than one and
    # a half grid cells, so that no 4-connected path slips through a wall between two cells).
    clearance = max(scenario.perception_config.head_radius, 0.75 * step)
    for guard in scenario.guards:
        blocked |= distance_to_segments(points, [guard]) <= guard.thickness / 2 + clearance
    for lo, hi in footprints:
        blocked |= np.all((points >= lo) & (points <= hi), axis=1)
    passable = ~blocked.reshape(X.shape)
    labels, _ = ndimage.label(passable)  # 4-connected: a wall 1.5 cells thick is tight
    border = np.zeros_like(passable)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    seeds = np.unique(labels[border & passable])
    return np.isin(labels, seeds[seeds > 0])


def compute_coverage(
    scenario: Scenario,
    *,
    heights_m: np.ndarray | None = None,
    grid_step_m: float = 0.02,
    views: list[CameraView] | None = None,
) -> CoverageResult:
    """Coverage of the scenario's protective area.

    Args:
        scenario: the cell.
        heights_m: head-top heights to check; default 1.0 m (crouching) to 1.95 m in 5 cm steps.
        grid_step_m: floor grid spacing.
        views: the cameras (default :func:`camera_views`).

    Returns:
        The coverage on the grid.
    """
    if heights_m is None:
        heights_m = np.round(np.arange(1.0, 1.95 + 1e-9, 0.05), 4)
    heights_m = np.asarray(heights_m, dtype=float)
    if not grid_step_m > 0:
        raise ValueError(f"grid_step_m={grid_step_m!r} must be > 0")
    views = camera_views(scenario) if views is None else views
    model = robot_model(dataclasses.replace(scenario, operators=[]))
    base = model.p_WBase[:2]
    radius = protective_radius(scenario)
    # The grid reaches past the protective area and every guard: its border is the open world.
    extent = radius
    for guard in scenario.guards:
        extent = max(extent, float(np.abs(np.asarray(guard.points) - base).max()))
    n = int(math.ceil(extent / grid_step_m)) + 3
    offsets = np.arange(-n, n + 1) * grid_step_m
    xs, ys = base[0] + offsets, base[1] + offsets
    X, Y = np.meshgrid(xs, ys)
    inside = np.hypot(X - base[0], Y - base[1]) <= radius
    r_head = scenario.perception_config.head_radius
    per_camera = {v.name: np.zeros((len(heights_m),) + X.shape, dtype=bool) for v in views}
    for k, h in enumerate(heights_m):
        centres = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, h - r_head)])
        for view in views:
            per_camera[view.name][k] = sees_whole_head(view, centres, r_head).reshape(X.shape)
    covered = np.any(np.stack(list(per_camera.values())), axis=0)
    reachable = reachable_mask(xs, ys, scenario=scenario, footprints=furniture_footprints(scenario))
    ssm = scenario_ssm(scenario)
    return CoverageResult(
        heights_m=heights_m,
        xs_m=xs,
        ys_m=ys,
        inside=inside,
        covered=covered,
        per_camera=per_camera,
        radius_m=radius,
        p_WBase_xy=np.asarray(base),
        S_a_m=ssm.S_a_m,
        S_b_m=ssm.S_b_m,
        reachable=reachable,
        guards=list(scenario.guards),
    )


def region_polygons(xs: np.ndarray, ys: np.ndarray, mask: np.ndarray) -> list[list[list[float]]]:
    """Outlines of the True region of a grid mask, as closed [x, y] polygons (metres)."""
    import contourpy  # matplotlib's contouring library, already installed with it

    padded = np.pad(mask.astype(float), 1)
    step_x, step_y = xs[1] - xs[0], ys[1] - ys[0]
    px = np.concatenate([[xs[0] - step_x], xs, [xs[-1] + step_x]])
    py = np.concatenate([[ys[0] - step_y], ys, [ys[-1] + step_y]])
    lines = contourpy.contour_generator(px, py, padded).lines(0.5)
    return [np.round(line, 3).tolist() for line in lines if len(line) >= 3]


def coverage_summary(result: CoverageResult) -> dict:
    """What ``coverage.json`` holds."""
    fractions = result.covered_fraction()
    reachable_fractions = result.covered_fraction_reachable()
    blind = result.blind()
    holes = result.holes()
    return {
        "protective_radius_m": result.radius_m,
        "zone_boundaries_m": {"S_a": result.S_a_m, "S_b": result.S_b_m},
        "cameras": list(result.per_camera),
        "grid_step_m": float(result.xs_m[1] - result.xs_m[0]),
        "heights": [
            {
                "head_height_m": float(h),
                "covered_fraction": float(f),
                "covered_fraction_reachable": float(g),
                "blind_area_m2": float(blind[k].sum() * (result.xs_m[1] - result.xs_m[0]) ** 2),
                "blind_region": region_polygons(result.xs_m, result.ys_m, blind[k]),
                "hole_area_m2": float(holes[k].sum() * (result.xs_m[1] - result.xs_m[0]) ** 2),
                "hole_region": region_polygons(result.xs_m, result.ys_m, holes[k]),
            }
            for k, (h, f, g) in enumerate(
                zip(result.heights_m, fractions, reachable_fractions, strict=True)
            )
        ],
        "covered_fraction_min": float(fractions.min()),
        "fully_covered": bool(np.all(fractions >= 1.0)),
        # Blind and reachable: a person can stand there unseen.
        "has_holes": bool(holes.any()),
        "guards": [guard.name for guard in result.guards],
    }


def plot_coverage(result: CoverageResult, path: pathlib.Path, *, footprint_height_m=1.75) -> None:
    """The map: blind share of heights per point, camera footprints, zone rings."""
    import matplotlib  # deferred: matplotlib takes a second to import

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    blind_share = result.holes().mean(axis=0).astype(float)
    blind_share[~result.inside] = np.nan
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    extent = [result.xs_m[0], result.xs_m[-1], result.ys_m[0], result.ys_m[-1]]
    image = ax.imshow(
        blind_share, origin="lower", extent=extent, cmap="Reds", vmin=0, vmax=1, alpha=0.85
    )
    fig.colorbar(image, ax=ax, label="share of head heights not seen (and reachable)")
    for start, end, k in guard_segments(result.guards):
        ax.plot(
            [start[0], end[0]], [start[1], end[1]], color="#b8860b", lw=3, label="guards (fences)"
        )
        del k
    k = int(np.argmin(np.abs(result.heights_m - footprint_height_m)))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, seen) in enumerate(result.per_camera.items()):
        for line in region_polygons(result.xs_m, result.ys_m, seen[k]):
            xy = np.asarray(line)
            ax.plot(
                xy[:, 0],
                xy[:, 1],
                color=colours[i % len(colours)],
                lw=1.5,
                label=f"{name}, heads at {result.heights_m[k]:.2f} m" if line else None,
            )
    rings = {}
    for radius, label in (
        (result.S_a_m, "S_a (red)"),
        (result.S_b_m, "S_b (yellow)"),
        (result.radius_m, "protective area"),
    ):
        rings.setdefault(round(radius, 3), []).append(label)
    for radius, labels in rings.items():
        ax.add_patch(plt.Circle(result.p_WBase_xy, radius, fill=False, color="k", lw=1, ls="--"))
        ax.annotate(
            " = ".join(labels),
            (result.p_WBase_xy[0], result.p_WBase_xy[1] + radius),
            fontsize=7,
            ha="center",
            va="bottom",
        )
    ax.plot(*result.p_WBase_xy, "k+", ms=10)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    covered = result.covered_fraction()
    ax.set_title(
        f"protective area seen: {covered.min():.1%} at the worst head height,\n"
        f"{covered.max():.1%} at the best (heights {result.heights_m[0]:.2f}-"
        f"{result.heights_m[-1]:.2f} m)",
        fontsize=10,
    )
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=False))
    ax.legend(unique.values(), unique.keys(), loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_coverage(result: CoverageResult, out: pathlib.Path) -> dict:
    """Writes ``coverage.json`` and ``coverage.png`` to ``out``; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = coverage_summary(result)
    (out / "coverage.json").write_text(json.dumps(summary, indent=1))
    plot_coverage(result, out / "coverage.png")
    return summary


def coverage_verdict(scenario: Scenario, *, source: str = "scenario") -> str:
    """One line on the scenario's holes (blind and reachable), or "" when it has none.

    Checks the head heights of ``scenario.coverage`` on its grid.
    """
    config = scenario.coverage
    low, high = config.head_heights
    heights = np.round(np.arange(low, high + 1e-9, config.height_step), 4)
    result = compute_coverage(scenario, heights_m=heights, grid_step_m=config.grid_step)
    holes = result.holes()
    if not holes.any():
        return ""
    step = float(result.xs_m[1] - result.xs_m[0])
    areas = holes.sum(axis=(1, 2)) * step**2
    worst = int(np.argmax(areas))
    rows, cols = np.nonzero(holes[worst])
    centre = (result.xs_m[cols].mean(), result.ys_m[rows].mean())
    with_holes = result.heights_m[areas > 0]
    return (
        f"{source}: the protective area (radius {result.radius_m:.2f} m) has blind regions "
        f"that people can reach, at head heights {with_holes.min():.2f}-{with_holes.max():.2f} m "
        f"(up to {areas[worst]:.2f} m^2 at {result.heights_m[worst]:.2f} m, centred near "
        f"({centre[0]:.2f}, {centre[1]:.2f})); add cameras, or guards (fences) that close them "
        "(see `barrierless coverage`), or set coverage.allow_blind_regions: true for an experiment"
    )
