# The simulated cell with an ABB YuMi instead of Baxter: the default cell (cell.sim.yaml) with every
# service that knows the robot naming yumi. One machine, local Zenoh peers, no router.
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
      robot: yumi
      seed: 0
      participant_seed: 1
      worker_waits_for: [safety, planner, arm, task]   # the start signal: the worker begins with the robot
      camera: {width_px: 320, height_px: 240, rate_hz: 15.0}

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
      robot: yumi
      layout: picking-v1

  - name: planner
    module: services.planner
    restart: {policy: on-failure, max_restarts: 3, delay_s: 1.0}
    inputs:
      joint_state: twin/joint_state
    config:
      robot: yumi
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
      robot: yumi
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
      robot: yumi

  - name: recorder
    module: services.recorder
    restart: {policy: on-failure, max_restarts: 5, delay_s: 0.5}
    inputs:
      all: "*"
    config:
      image_rate_hz: 5.0
