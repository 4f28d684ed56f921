# The default cell, seen by its five ceiling Kinect v1s (`cameras`' default,
# barrierless.camera_layouts: 640 x 480, fx = fy = 525 px, 3.45 m up, looking straight down),
# placed by a search over ceiling layouts so that every point of the protective area a person
# can reach is seen with the whole head disc at every head height from 1.0 m to 1.95 m
# (`barrierless coverage --scenario covered_cell`: no hole). Perception fuses them in one world
# tracker.
#
# The walk of the coverage issue: an operator comes from (0, 2.6), the +y side the one-camera
# cell cannot see, at 1.6 m/s straight at the robot, stands 3 s at the table's edge (0, 0.64),
# deep in red, and walks back.
mode: static
perception: rendered
duration: 8.0
random_seed: 5
operators:
- name: walker
  height: 1.75
  body_radius: 0.22
  start_time: 0.5
  path:
  - {xy: [0.0, 2.6], speed: 1.6}
  - {xy: [0.0, 0.64], speed: 1.2, pause: 3.0}
  - {xy: [0.0, 2.6]}
