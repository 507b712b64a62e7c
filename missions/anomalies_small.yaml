# Surface anomalies, small and fast, for the tests (and a quick look): a close sweep of leg B at
# 0.38 m (the paper: anomalies show best nearer the board than screws; its 50 cm depth cut), the
# anomaly detector on every D415 frame of it, merged on the surface's (s, t) grid when the
# 'anomalies' stage starts. Leg B of the default scene has one discoloration and one crack. Then
# the registrar (the sweep's overview Kinect frame its site model) places them, and the laser
# cross-line is servoed onto each as a frame taken with the module off sees it.
name: anomalies_small
description: close sweep of leg B, surface anomalies (discoloration, cracks) merged on the wall, registered, highlighted (lockstep)
seed: 7
stop_when: [sequencer]
duration_s: 1200
heartbeat_timeout_s: 30
clock: {provider: sim, real_time_factor: null, lockstep: true}
scene: {room: {obstacles: 0}}
site:
  bounds: {min_m: [-1.0, -1.5, 0.0], max_m: [6.8, 3.3, 2.9]}
  floor_z_m: 0.0
  track: {length_m: 5.8}
  nominal_surfaces:
    - {id: wall_a, start_m: [2.1, 1.6], end_m: [3.6, 1.6], height_m: 1.98}
    - {id: wall_b, start_m: [3.6, 1.6], end_m: [3.6, 0.855], height_m: 1.98}
robot: {}
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {d415_scale: 0.5, observable_poses: 0}
    inputs: {trajectory: arm/trajectory, capture: [sweep/capture, highlight/capture]}
  - name: arm
    component: components.arm.controller:ArmController
    inputs: {goal: [sweep/goal, highlight/goal], joint_states: sim/joint_states}
  - name: sequencer
    component: components.sequencer.node:StageSequencer
    config: {stages: [close_scan, anomalies, register, highlight]}
    inputs: {status: [sweep/status, anomalies/status, registrar/status, highlight/status]}
  - name: sweep
    component: components.sweep.node:Sweep
    config: {faces: [wall_b], rows: 9, rows_span_m: [0.25, 1.8], columns_per_metre: 2.7, standoff_m: 0.38, overview: true,
             speed_scale: 1.0, stage: close_scan}
    inputs: {stage: sequencer/stage, result: arm/result, captures: sim/captures}
  - name: anomalies
    component: components.anomalies.node:AnomalyDetector
    inputs: {capture: sim/captures, stage: sequencer/stage}
  - name: registrar
    component: components.registration.node:Registrar
    config: {site_stage: close_scan, from_stage: close_scan}   # the sweep's overview Kinect frame is the site model
    inputs: {capture: sim/captures, stage: sequencer/stage, anomalies: anomalies/anomalies}
  - name: highlight
    component: components.highlight.node:Highlighter
    config: {speed_scale: 1.0, kinds: [crack, discoloration]}
    inputs: {stage: sequencer/stage, defects: registrar/defects, anomalies: registrar/anomalies, result: arm/result,
             captures: sim/captures}
