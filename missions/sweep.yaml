# The walking skeleton (`qam run missions/sweep.yaml`, ~3 min): the simulated robot sweeps both
# faces of the wall mockup, as drawn (`site.nominal_surfaces`: no exploration, no planners), and
# captures frames with the exploration and inspection cameras and the laser range finders. The
# robot knows only its `site:` (and its own errors' magnitudes, `robot:`); the `scene:` is the truth
# the simulator builds and the evaluator compares with. `make run` runs missions/inspect.yaml, the paper's
# whole inspection, where planners replace the sweep.
name: sweep
description: sim + arm controller + fixed inspection sweep of the L-shaped mockup (lockstep)
seed: 7
stop_when: [sweep]
duration_s: 600
heartbeat_timeout_s: 15
clock: {provider: sim, real_time_factor: 2.0, lockstep: true}
scene: {}                     # the truth: paper defaults; see `qam schema mission` -> SceneSpec
site:                         # what the robot knows in advance
  bounds: {min_m: [-1.0, -1.5, 0.0], max_m: [6.8, 3.3, 2.9]}
  floor_z_m: 0.0
  track: {length_m: 5.8}
  nominal_surfaces:           # the drawing of the L-shaped mockup: 1500 x 745 x 1980 mm, square
    - {id: wall_a, start_m: [2.1, 1.6], end_m: [3.6, 1.6], height_m: 1.98}
    - {id: wall_b, start_m: [3.6, 1.6], end_m: [3.6, 0.855], height_m: 1.98}
robot: {}                     # calibration and encoder errors of a calibrated arm (README)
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
