# The default simulated cell: one machine, local Zenoh peers, no router.
# Services connect to the supervisor's session at bus.listen; gossip introduces them to each other.
# The twin stands in for the camera, the worker and the robot's hardware; perception (the oracle detector
# by default, or --set perception.detector=classical), intent, safety, planner, arm and task run the robot
# side; the recorder records everything.
# Every service that knows the robot names it: to run YuMi, use cell.sim.yumi.yaml.
version: 1
cell: sim
description: simulated HRC cell (digital twin), everything on this machine
run_dir: runs

bus:
  mode: peer
  listen: [tcp/127.0.0.1:7447]
  service_listen: [tcp/127.0.0.1:0]
  multicast_scouting: false

services:
  - name: twin
    module: services.twin
    restart: {policy: on-failure, max_restarts: 3, delay_s: 1.0}
    inputs:
      joint_command: arm/joint_command
      gripper_command: arm/gripper_command
      step_done: "*/step_done"        # answers to a lockstep clock (twin.mode=lockstep)
    config:
      scene: picking-v1
      robot: baxter
      seed: 0
      # Evaluation participant 3 (never trained on): in real time Baxter's first apple came 30-35 s after
      # the start in four sessions of 75 s, 4-5 apples in each. Participant 1, the default before, kept its hands
      # over the bench's middle (BL and BR occupied at 91 % of decisions): the robot's first apple came after
      # 35-130 s in 5 of 11 runs, and none in the other 6 (60-120 s each).
      participant_seed: 3
      worker_waits_for: [safety, planner, arm, task]   # the start signal: the worker begins with the robot
      # 2.8 m up, not the default 2.45: from there Baxter's head (its display, 1.9 m up between the
      # camera and the bench) hid the worker's hands in ~30 % of frames and the robot stopped for them
      # (an unseen hand counts at 1.6 m/s); from 2.8 m, 6-8 % (robot at home, 40 s of participant 1).
      camera: {width_px: 320, height_px: 240, rate_hz: 15.0, eye_m: [0.0, 1.0, 2.8]}

  - name: perception
    module: services.perception
    restart: {policy: on-failure, max_restarts: 5, delay_s: 0.5}
    inputs:
      scene: twin/scene/moving
      camera_info: twin/camera_info
      rgb: twin/rgb
      depth: twin/depth
    config:
      detector: oracle

  - name: intent
    module: services.intent
    restart: {policy: on-failure, max_restarts: 5, delay_s: 0.5}
    inputs:
      skeleton: twin/skeleton
      clock: twin/clock
    config:
      layout: picking-v1

  - name: safety
    module: services.safety
    restart: {policy: on-failure, max_restarts: 5, delay_s: 0.5}
    inputs:
      skeleton: twin/skeleton
      joint_state: twin/joint_state
      clock: twin/clock
    config:
      robot: baxter
      layout: picking-v1

  - name: planner
    module: services.planner
    restart: {policy: on-failure, max_restarts: 3, delay_s: 1.0}
    inputs:
      joint_state: twin/joint_state
    config:
      robot: baxter
      layout: picking-v1

  - name: arm
    module: services.arm
    restart: {policy: on-failure, max_restarts: 3, delay_s: 1.0}
    inputs:
      safety: safety/safety
      trajectory: task/trajectory
      gripper: task/gripper_command
      estop: "*/estop"
      joint_state: twin/joint_state
      gripper_state: twin/gripper_state
      collision: twin/collision
      clock: twin/clock
    config:
      robot: baxter
      driver: sim

  - name: task
    module: services.task
    restart: {policy: on-failure, max_restarts: 3, delay_s: 1.0}
    inputs:
      objects: perception/objects
      arm_status: arm/arm_status
      gripper_state: twin/gripper_state
      skeleton: twin/skeleton
      intent: intent/intent
      reset: twin/reset
      joint_state: twin/joint_state
      clock: twin/clock
    config:
      strategy: intent
      robot: baxter

  - name: recorder
    module: services.recorder
    restart: {policy: on-failure, max_restarts: 5, delay_s: 0.5}
    inputs:
      all: "*"
    config:
      image_rate_hz: 5.0
