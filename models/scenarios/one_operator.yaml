# One operator walks in from the green zone, through yellow into red, stands next to the
# table for 2 s and walks back out: green -> yellow -> red -> yellow -> green.
# Fields not given here take the defaults of barrierless.scenario.Scenario.
mode: static
duration: 12.0
random_seed: 1
operators:
- name: alice
  height: 1.75
  body_radius: 0.22
  start_time: 1.0
  path:
  - {xy: [2.60, 0.50], speed: 1.2}
  - {xy: [0.30, 0.68], speed: 1.0, pause: 2.0}
  - {xy: [2.60, -0.60]}
