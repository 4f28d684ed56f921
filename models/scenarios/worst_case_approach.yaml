# The paper's worst case (Sec. III-A): the arm is extended to its full reach toward an
# operator who walks straight at the gripper at v_h = 1.6 m/s (ISO 13855).
# The arm sweeps its outstretched gripper +-0.35 rad about the -y axis (tcp 0.73 m from the
# base axis, 0.92 m above the floor); the operator comes in along -y, reaches in to 0.60 m from
# the base axis (deep in red) for 1.5 s and walks back out.
# Zones: green -> yellow -> red -> yellow -> green.
mode: static
# The default cell, but its arm stretched out over the table's -y edge at the routine's start
# hides a 0.05 m^2 patch of floor beside the table from the cameras at crouching height (1.0 m
# head tops; `barrierless coverage --scenario worst_case_approach`): the scenario runs as an
# experiment, and its report says so first.
coverage: {allow_blind_regions: true}
duration: 6.0
random_seed: 3
routine:
  dwell: 0.0
  # Base sweep about q1 = 1.3344 rad (tcp azimuth -90 deg); shoulder and elbow straight.
  joint_waypoints:
  - [0.9844, 0.0, 0.0, -2.8798, -1.3297, 0.0]
  - [1.6844, 0.0, 0.0, -2.8798, -1.3297, 0.0]
  - [0.9844, 0.0, 0.0, -2.8798, -1.3297, 0.0]
  joint_gripper_closed: [false, false, false]
operators:
- name: walker
  height: 1.75
  body_radius: 0.22
  start_time: 0.5
  path:
  - {xy: [0.0, -2.60], speed: 1.6}
  - {xy: [0.0, -0.60], speed: 1.6, pause: 1.5}
  - {xy: [0.0, -2.60]}
