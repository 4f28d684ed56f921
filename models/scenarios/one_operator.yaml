# One operator walks in from the green zone, through yellow into red,
# stands 2 s beside the table and walks back out: green -> yellow -> red -> yellow -> green.
# The default cell: its five ceiling cameras see the whole protective area.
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
  - {xy: [0.40, -2.60], speed: 1.2}
  - {xy: [0.25, -0.68], speed: 1.0, pause: 2.0}
  - {xy: [-0.30, -2.60]}
