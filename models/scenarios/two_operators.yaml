# Two operators. Bob crosses in front of the robot through yellow; Alice comes in from
# the other side as Bob leaves, enters red (the closest operator decides:
# the robot stops), leaves, and Bob comes back for a second pass into red.
# Each operator crosses green -> yellow -> red and back out.
mode: static
duration: 20.0
random_seed: 2
operators:
- name: alice
  height: 1.68
  body_radius: 0.21
  start_time: 3.0
  path:
  - {xy: [-0.40, 2.60], speed: 1.3}
  - {xy: [-0.30, 0.70], speed: 1.0, pause: 1.5}
  - {xy: [-0.50, 2.60]}
- name: bob
  height: 1.85
  body_radius: 0.24
  start_time: 1.0
  path:
  - {xy: [2.60, -1.60], speed: 1.1}
  - {xy: [1.00, -0.60], speed: 1.1}
  - {xy: [1.20, 0.60], speed: 1.1}
  - {xy: [2.60, 1.60], speed: 1.2, pause: 3.0}
  - {xy: [0.35, -0.68], speed: 1.0, pause: 1.5}
  - {xy: [2.60, -1.00]}
