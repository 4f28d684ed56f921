# The default cell with a position allowance: Z_d = 3 cm (ISO/TS 15066's operator position
# uncertainty, from the rendered chain's measured errors on held-out people: README "Z_d for
# the offsets"), so every zone grows by 3 cm, and six ceiling Kinect v1s (the default camera's
# geometry, 3.45 m up, looking straight down) placed by a search over ceiling layouts
# (benchmarks/search_camera_layout.py --cameras 6 --tries 250 --grid 0.04 --seed 3 --step 0.25
# --scenario_text "{ssm: {operator_position_uncertainty: 0.03}}") so that the grown protective
# area is seen wherever a person can reach it, at every head height from 1.0 m to 1.95 m
# (`barrierless coverage --scenario six_camera_cell`: no hole). The default cell's five do not
# stretch to it. Perception fuses them in one world tracker. The walk is two_operators'.
mode: static
perception: rendered
duration: 20.0
random_seed: 2
ssm: {operator_position_uncertainty: 0.03}
cameras:
- config: {name: east, X_PB: {base_frame: world, translation: [0.968, 0.007, 3.45],
           rotation: !Rpy {deg: [180, 0, 90]}}}
- config: {name: north_east, X_PB: {base_frame: world, translation: [0.599, 0.949, 3.45],
           rotation: !Rpy {deg: [180, 0, 0]}}}
- config: {name: north_west, X_PB: {base_frame: world, translation: [-0.686, 0.93, 3.45],
           rotation: !Rpy {deg: [180, 0, 0]}}}
- config: {name: west, X_PB: {base_frame: world, translation: [-0.729, -0.221, 3.45],
           rotation: !Rpy {deg: [180, 0, 0]}}}
- config: {name: south_west, X_PB: {base_frame: world, translation: [-0.596, -0.997, 3.45],
           rotation: !Rpy {deg: [180, 0, 0]}}}
- config: {name: south_east, X_PB: {base_frame: world, translation: [0.484, -0.923, 3.45],
           rotation: !Rpy {deg: [180, 0, 0]}}}
operators:
- name: alice
  height: 1.68
  body_radius: 0.21
  start_time: 4.5
  path:
  - {xy: [-0.10, -2.60], speed: 1.3}
  - {xy: [-0.30, -0.70], speed: 1.0, pause: 1.5}
  - {xy: [-0.60, -2.60]}
- name: bob
  height: 1.85
  body_radius: 0.24
  start_time: 1.0
  path:
  - {xy: [0.70, -2.60], speed: 1.1}
  - {xy: [0.60, -1.20], speed: 1.1}
  - {xy: [-0.60, -1.10], speed: 1.1}
  - {xy: [0.70, -2.20], speed: 1.2, pause: 3.0}
  - {xy: [0.30, -0.68], speed: 1.0, pause: 1.5}
  - {xy: [0.70, -2.60]}
