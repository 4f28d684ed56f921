# One operator walks to the table's edge, crouches there for 5 s (head top down from 1.80 m
# to 1.05 m, as if picking a part up from the floor beside the table), stands up and walks
# back out. In the default cell: its five ceiling cameras must follow his head down and up
# again, and he stays in red (the arm at standstill) all the while he is down.
mode: static
perception: rendered
duration: 14.0
random_seed: 3
operators:
- name: carol
  height: 1.80
  body_radius: 0.22
  start_time: 1.0
  path:
  - {xy: [-0.50, -2.60], speed: 1.2}
  - {xy: [0.05, -0.68], speed: 1.0, pause: 5.0, crouch: 0.75}
  - {xy: [0.60, -2.60]}
