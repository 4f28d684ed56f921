"""Replanning latency of the avoidance mode: conflict detected -> new path ready.

Builds the avoidance-mode safety controller of the default cell (one seen-operator slot) and
draws two sets of seeded placements of the arm at rest and one seen operator standing:

- broad: the arm anywhere in the routine's motion, the operator at a random bearing within
  60 degrees of +x (where the arm swings) 0.7-1.0 m from the base axis;
- beside the table: the arm early in its move from above pick to above place, the operator
  0.7-0.85 m out along +x (+-0.1 m): a set chosen so that detours exist.

Placements whose path ahead (the mode's horizon) meets him are timed through the replanner's
own code:

- the conflict check of the path ahead (what the replanner runs every cycle);
- the replanning from rest (`AvoidanceReplanner._replan`: the way to the routine's next waypoint
  by `plan_detour`, its toppra retiming by `plan_nominal_path`, the check of the retimed path),
  whether it ends in a detour or in "blocked" (no detour: the arm stays stopped).

In the simulation the arm must first come to rest after the conflict (the category-2 stop, at
most ssm.stop_time = 0.4 s); that wait is not part of the figure. Printed in the same run for
reference: one Drake InverseKinematics solve with the minimum-distance constraint, one
collision check, and the routine's own toppra planning.

    .venv/bin/python benchmarks/bench_replan.py [--placements 200] [--seed 0]
"""

import argparse
import time

import numpy as np

from barrierless.diagrams.safety_controller import make_safety_controller, robot_model
from barrierless.scenario_loading import load_scenario
from barrierless.systems.nominal_path import plan_nominal_path


def _stats(name: str, seconds: list[float]) -> str:
    ms = 1e3 * np.asarray(seconds)
    if not len(ms):
        return f"{name:<44} (none)"
    return (
        f"{name:<44} median {np.median(ms):7.2f} ms   p95 {np.percentile(ms, 95):7.2f} ms   "
        f"max {np.max(ms):7.2f} ms   (n={len(ms)})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--placements", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    scenario = load_scenario(
        None,
        scenario_text="{mode: avoidance, perception: ground_truth, "
        "operators: [{name: a, path: [{xy: [2.5, 0]}]}]}",
    )
    model = robot_model(scenario)
    controller = make_safety_controller(scenario, model=model)
    replanner = controller.GetSubsystemByName("avoidance_replanner")
    state = replanner.get_state(replanner.CreateDefaultContext())
    routine = state.active
    rng = np.random.default_rng(args.seed)
    moving = [tau for tau in np.arange(0.0, routine.duration, 0.01) if np.any(routine.eval(tau)[1])]
    # Where the move from above pick (waypoint 3) to above place (4) runs.
    swing = [tau for tau in moving if routine.arrivals[3] < tau < routine.arrivals[4]]

    def draw_broad():
        bearing = rng.uniform(-np.pi / 3, np.pi / 3)
        distance = rng.uniform(0.7, 1.0)
        offset = distance * np.array([np.cos(bearing), np.sin(bearing)])
        return float(rng.choice(moving)), model.p_WBase[:2] + offset

    def draw_beside():
        offset = np.array([rng.uniform(0.7, 0.85), rng.uniform(-0.1, 0.1)])
        early = swing[: max(1, len(swing) // 3)]
        return float(rng.choice(early)), model.p_WBase[:2] + offset

    for name, draw in (("broad", draw_broad), ("beside the table", draw_beside)):
        checks, replans, detours, blocked, reasons = [], [], [], [], {}
        for _ in range(args.placements):
            tau, xy = draw()
            seen = np.array([xy[0], xy[1], rng.uniform(1.5, 1.95), 1.0])
            obstacles = replanner.obstacles(seen, None)
            start = time.perf_counter()
            conflict = replanner.conflict_ahead(routine, tau, obstacles)
            checked = time.perf_counter()
            if not conflict:
                continue
            q_rest = routine.position_velocity(tau)[0]
            new = replanner._replan(state, tau, q_rest, obstacles, seen)
            done = time.perf_counter()
            checks.append(checked - start)
            replans.append(done - start)
            (detours if new.phase == "offered" else blocked).append(done - start)
            if new.phase != "offered":
                reasons[new.last_failure] = reasons.get(new.last_failure, 0) + 1
        print(
            f"{name}: {args.placements} seeded placements (seed {args.seed}), {len(replans)} "
            f"with a conflict ahead: {len(detours)} detours, {len(blocked)} blocked {reasons}"
        )
        print(_stats("  conflict check of the path ahead", checks))
        print(_stats("  conflict detected -> new path ready (all)", replans))
        print(_stats("    ... ending in a detour", detours))
        print(_stats("    ... ending blocked (no detour)", blocked))

    scene = replanner._scene
    scene.set_obstacles(replanner.obstacles(np.array([0.75, 0.0, 1.75, 1.0]), None), 0.0)
    ik, check, toppra = [], [], []
    for k in range(20):
        q_seed = 0.5 * (model.q_waypoints[3] + model.q_waypoints[4])
        start = time.perf_counter()
        scene.ik_via(q_seed + 0.01 * k)
        ik.append(time.perf_counter() - start)
        start = time.perf_counter()
        scene.collides(q_seed)
        check.append(time.perf_counter() - start)
    for _ in range(3):
        start = time.perf_counter()
        plan_nominal_path(
            q_waypoints=model.q_waypoints,
            gripper_closed=model.gripper_closed,
            dwell_s=scenario.routine.dwell,
            velocity_limits=model.arm_velocity_limits,
            acceleration_limits=np.asarray(scenario.robot_limits.acceleration),
            stop_time_s=scenario.ssm.stop_time,
            stop_deceleration_limits=np.asarray(scenario.stops.deceleration),
            update_period_s=scenario.rates.control_period,
        )
        toppra.append(time.perf_counter() - start)

    print("reference, same run:")
    print(_stats("  one IK solve (minimum distance)", ik))
    print(_stats("  one collision check", check))
    print(_stats("  toppra planning of the routine loop", toppra))


if __name__ == "__main__":
    main()
