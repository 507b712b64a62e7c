# The paper's three stages on the simulated mockup, the robot knowing only its site:
#   1. explore the unknown room (frontiers, I_f), 2. reconstruct the mockup's volume in detail
#   (next-best views by mean entropy), 3. segment it and scan the chosen faces square at 0.5 m.
# Then the detectors: flatness and the corner angle on the dense cloud, screws (Hough + CNN on every
# D415 frame) and their laser check. Coverage is measured afterwards from the recorded depth at the true poses:
#   python -m components.evaluate.coverage recordings/latest
name: explore
description: stages 1 -> 2 -> 3 (exploration, next-best view, local scanning) in lockstep
seed: 7
stop_when: [sequencer]
duration_s: 5000
heartbeat_timeout_s: 30
clock: {provider: sim, real_time_factor: null, lockstep: true}
scene: {}                     # the truth (paper defaults)
site:
  bounds: {min_m: [-1.0, -1.5, 0.0], max_m: [6.8, 3.3, 2.9]}
  track: {length_m: 5.8}
  clear: [{min_m: [-0.6, -0.7, 0.0], max_m: [6.4, 0.7, 2.6]}]   # the track's corridor, checked empty
defs:
  target: &target {min_m: [1.9, 0.7, 0.0], max_m: [3.8, 1.8, 2.1]}   # stage 2 volume: around the mockup
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {d415_scale: 0.5, joint_state_hz: 25, initial_joints: [0.5, 0.0, -0.2, 0.3, 1.5708, 1.2, 0.0]}
    inputs: {trajectory: arm/trajectory, capture: [explorer/capture, nbv/capture, scanner/capture, screw_check/capture]}
  - name: arm
    component: components.arm.controller:ArmController
    inputs: {goal: [explorer/goal, nbv/goal, scanner/goal, screw_check/goal], joint_states: sim/joint_states,
             map_info: mapper/info, map_updates: mapper/updates,
             fine_info: mapper/fine_info, fine_updates: mapper/fine_updates}
  - name: mapper
    component: components.mapping.node:Mapper
    config: {dense_from_stage: scan, carve_margin_m: 0.08, fine: {box: *target, resolution_m: 0.02}}
    inputs: {capture: sim/captures, stage: sequencer/stage}
  - name: sequencer
    component: components.sequencer.node:StageSequencer
    config: {stages: [explore, nbv, segment, scan, geometry, screws]}
    inputs: {status: [explorer/status, nbv/status, segmenter/status, scanner/status, geometry/status,
                      screw_check/status]}
  - name: explorer
    component: components.exploration.node:Explorer
    config: {max_views: 280, patience_views: 60, min_gain: 0.0005, speed_scale: 1.0, travel_posture: [0.0, -0.2, 0.3, 1.5708, 1.2, 0.0]}
    inputs: {stage: sequencer/stage, result: arm/result, captures: sim/captures, map_info: mapper/info,
             map_updates: mapper/updates, map_stats: mapper/stats}
  - name: nbv
    component: components.nbv.node:NextBestView
    config: {target: *target, speed_scale: 1.0}
    inputs: {stage: sequencer/stage, result: arm/result, captures: sim/captures, map_info: mapper/fine_info,
             map_updates: mapper/fine_updates, map_stats: mapper/fine_stats,
             obstacles_info: mapper/info, obstacles_updates: mapper/updates}
  - name: segmenter
    component: components.segmentation.node:Segmenter
    config: {target: *target}
    inputs: {stage: sequencer/stage, map_info: mapper/fine_info, map_updates: mapper/fine_updates}
  - name: scanner
    component: components.scanning.node:Scanner
    config: {speed_scale: 1.0}
    inputs: {stage: sequencer/stage, patches: segmenter/patches, dense: mapper/dense, result: arm/result,
             captures: sim/captures,
             map_info: mapper/info, map_updates: mapper/updates, map_stats: mapper/stats,
             fine_info: mapper/fine_info, fine_updates: mapper/fine_updates}
  - name: geometry
    component: components.geometry.node:GeometryDetector
    config: {threshold_mm: 10.0, expected_angle_deg: 90.0}
    inputs: {stage: sequencer/stage, patches: segmenter/patches, dense: mapper/dense}
  - name: screws
    component: components.screws.node:ScrewDetector
    inputs: {capture: sim/captures}
  - name: screw_check
    component: components.screws.checker:ScrewChecker
    config: {speed_scale: 1.0}
    inputs: {stage: sequencer/stage, detections: screws/screws, patches: segmenter/patches, result: arm/result,
             captures: sim/captures}
