# The barrierless cell: floor, table, UR3 and gripper, and the overhead camera frame.
# World frame W: origin on the floor directly below the robot base, +z up; the robot's
# base frame has the world's orientation, 0.75 m up (on the table top).
directives:
- add_model:
    name: floor
    file: package://barrierless/floor.urdf
- add_weld:
    parent: world
    child: floor::floor

# Table top 1.2 m (x) x 0.8 m (y), top surface at z = 0.75 m, centred under the base.
- add_model:
    name: table
    file: package://barrierless/table.urdf
- add_weld:
    parent: world
    child: table::table_link

- add_model:
    name: ur3
    file: package://barrierless/ur3.urdf
- add_weld:
    parent: world
    child: ur3::base_link
    X_PC:
      translation: [0.0, 0.0, 0.75]

# The gripper's mounting face on the UR3 flange; its tcp is 0.1628 m along tool0's z.
- add_model:
    name: gripper
    file: package://barrierless/gripper_2f85.urdf
- add_weld:
    parent: ur3::tool0
    child: gripper::gripper_base

# The arm and gripper never collide with themselves in this model (the real UR3 has no
# self-collision protection either); filtering these pairs keeps minimum-distance
# constraints (IK, planners) about the robot and its surroundings only.
- add_collision_filter_group:
    name: robot
    members:
    - ur3::base_link
    - ur3::shoulder_link
    - ur3::upper_arm_link
    - ur3::forearm_link
    - ur3::wrist_1_link
    - ur3::wrist_2_link
    - ur3::wrist_3_link
    - gripper::gripper_base
    - gripper::left_finger
    - gripper::right_finger
    ignored_collision_filter_groups: [robot]

# Overhead Kinect: 3.45 m above the floor, looking straight down, 1 m off the base along -y
# with the image's long (u) axis along world +y, so that heads in the red, yellow and green
# zones are all in view (see default_camera() in core/scenario.py, which must match: a test
# checks it). Drake camera convention: +z out of the lens (world -z), +x right (u, world +y)
# and +y down (v, world +x) in the image.
- add_frame:
    name: camera
    X_PF:
      base_frame: world
      translation: [0.0, -1.0, 3.45]
      rotation: !Rpy { deg: [180.0, 0.0, 90.0] }
