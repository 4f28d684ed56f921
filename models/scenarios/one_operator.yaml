# One operator walks in under the camera from the green zone, through yellow into red,
# stands 2 s beside the table and walks back out: green -> yellow -> red -> yellow -> green.
# The path stays inside the default camera's view at head height (y in [-2.0, 0], |x| < 0.75).
# Fields not given here take the defaults of barrierless.scenario.Scenario.
mode: static
# The one-camera cell is blind on the +y side and beside the table (see `barrierless coverage`):
# this scenario runs anyway, as an experiment, and its report says so first. fenced_cell.yaml
# closes the blind sides with fences.
coverage: {allow_blind_regions: true}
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
