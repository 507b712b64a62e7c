# The default mission (`make run`, `qam run`): until the planners exist, the fixed sweep.
# The walking skeleton: the simulated robot sweeps both faces of the wall mockup, captures frames
# with the exploration and inspection cameras and the laser range finders, and records everything.
# The planners of later issues replace the sweep node.
name: sweep
description: sim + arm controller + fixed inspection sweep of the L-shaped mockup
seed: 7
stop_when: [sweep]
duration_s: 600
heartbeat_timeout_s: 15
clock: {provider: sim, real_time_factor: 2.0}
scene: {}                     # paper defaults; see `qam schema mission` -> SceneSpec
nodes:
  - name: sim
    component: components.sim.node:Sim
    inputs: {trajectory: arm/trajectory, capture: sweep/capture}
  - name: arm
    component: components.arm.controller:ArmController
    inputs: {goal: sweep/goal, joint_states: sim/joint_states}
  - name: sweep
    component: components.sweep.node:Sweep
    inputs: {result: arm/result, captures: sim/captures}
