# Two operators under the camera. Bob crosses in front of the robot through yellow and steps
# back into green; Alice then walks into red (the robot stops) and leaves; Bob comes back
# for a second pass into red. The closest operator decides the speed.
# Each operator crosses green -> yellow -> red and back out; the paths stay inside the
# default camera's view at head height (y in [-2.0, 0], |x| < 0.75) except where they start.
mode: static
# The one-camera cell is blind on the +y side and beside the table (see `barrierless coverage`):
# this scenario runs anyway, as an experiment, and its report says so first. fenced_cell.yaml
# closes the blind sides with fences.
coverage: {allow_blind_regions: true}
# Seen through the overhead depth camera, the CNN head detector, SORT and the estimator.
perception: rendered
duration: 20.0
random_seed: 2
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
