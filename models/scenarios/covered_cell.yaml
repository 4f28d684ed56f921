# The default cell covered by ceiling cameras: five Kinect v1s (the default camera's geometry,
# 640 x 480, fx = fy = 525 px, 3.45 m up, looking straight down), placed by a search over
# ceiling layouts so that every point of the protective area a person can reach is seen with
# the whole head disc at every head height from 1.0 m to 1.95 m (`barrierless coverage
# --scenario covered_cell`: no hole). Perception fuses them in one world tracker.
#
# The walk of the coverage issue: an operator comes from (0, 2.6), the +y side the one-camera
# cell cannot see, at 1.6 m/s straight at the robot, stands 3 s at the table's edge (0, 0.64),
# deep in red, and walks back.
mode: static
perception: rendered
duration: 8.0
random_seed: 5
cameras:
- config:
    name: east
    X_PB:
      base_frame: world
      translation: [0.98, -0.55, 3.45]
      rotation: !Rpy {deg: [180.0, 0.0, 90.0]}
- config:
    name: north_east
    X_PB:
      base_frame: world
      translation: [0.68, 0.93, 3.45]
      rotation: !Rpy {deg: [180.0, 0.0, 0.0]}
- config:
    name: north_west
    X_PB:
      base_frame: world
      translation: [-0.99, 0.91, 3.45]
      rotation: !Rpy {deg: [180.0, 0.0, 0.0]}
- config:
    name: west
    X_PB:
      base_frame: world
      translation: [-0.93, -0.56, 3.45]
      rotation: !Rpy {deg: [180.0, 0.0, 90.0]}
- config:
    name: south
    X_PB:
      base_frame: world
      translation: [0.00, -0.87, 3.45]
      rotation: !Rpy {deg: [180.0, 0.0, 90.0]}
operators:
- name: walker
  height: 1.75
  body_radius: 0.22
  start_time: 0.5
  path:
  - {xy: [0.0, 2.6], speed: 1.6}
  - {xy: [0.0, 0.64], speed: 1.2, pause: 3.0}
  - {xy: [0.0, 2.6]}
