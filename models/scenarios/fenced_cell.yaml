# The one-camera cell (the paper's one overhead Kinect), with fences on every side it does not see.
#
# The camera hangs 1 m off the base along -y and sees whole heads of every height from 1.0 m to
# 1.95 m only in a corridor on that side (|x| < 0.71 m at 1.95 m, see `barrierless coverage`).
# A fence square 3.2 m x 3.2 m around the base closes the rest of the protective area, and two
# corridor walls at x = +-0.62 m lead from its opening to the table: people reach the robot only
# where the camera sees them. `barrierless coverage --scenario fenced_cell --out DIR` finds no
# hole (blind and reachable) at any head height.
mode: static
# The one camera (`camera`, its default pose) instead of the default cell's five.
cameras: []
duration: 12.0
random_seed: 4
guards:
- name: outer_fence
  points: [[-0.62, -1.6], [-1.6, -1.6], [-1.6, 1.6], [1.6, 1.6], [1.6, -1.6], [0.62, -1.6]]
  height: 1.1
- name: corridor_left
  points: [[-0.62, -1.6], [-0.62, -0.4]]
  height: 1.1
- name: corridor_right
  points: [[0.62, -1.6], [0.62, -0.4]]
  height: 1.1
operators:
- name: alice
  height: 1.75
  body_radius: 0.22
  start_time: 1.0
  path:
  - {xy: [0.20, -2.60], speed: 1.2}
  - {xy: [0.25, -0.68], speed: 1.0, pause: 2.0}
  - {xy: [-0.20, -2.60]}
