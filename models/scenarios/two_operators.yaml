# Two operators in the default cell (five ceiling cameras, fused). Bob crosses in front of the robot through yellow and steps
# back into green; Alice then walks into red (the robot stops) and leaves; Bob comes back
# for a second pass into red. The closest operator decides the speed.
# Each operator crosses green -> yellow -> red and back out on the -y side; the paths also stay
# inside the one-camera cell's view at head height (y in [-2.0, 0], |x| < 0.75) except where they
# start, so `--scenario_text "{cameras: []}"` runs the same walk through that cell's one camera.
mode: static
# Seen through the five depth cameras, the CNN head detector and the world tracker.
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
