# The three stages, small and fast, for the tests (and a quick look): a 10 cm site map, a few
# exploration views, three next-best views, and leg A of the mockup scanned from 0.8 m; the
# registrar then measures the geometry again on the scan's frames (no screws: believed poses).
name: explore_small
description: stages 1 -> 2 -> 3, coarse and short, in lockstep
seed: 7
stop_when: [sequencer]
duration_s: 3000
heartbeat_timeout_s: 30
clock: {provider: sim, real_time_factor: null, lockstep: true}
scene: {mockup: {resolution_mm: 20, texture_mm_per_px: 2.0}}
site:
  bounds: {min_m: [-1.0, -1.5, 0.0], max_m: [6.8, 3.3, 2.9]}
  track: {length_m: 5.8}
  clear: [{min_m: [-0.6, -0.7, 0.0], max_m: [6.4, 0.7, 2.6]}]
defs:
  target: &target {min_m: [1.9, 0.7, 0.0], max_m: [3.8, 1.8, 2.1]}
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {d415_scale: 0.25, kinect_scale: 0.5, joint_state_hz: 25, observable_poses: 400,
             initial_joints: [0.5, 0.0, -0.2, 0.3, 1.5708, 1.2, 0.0]}
    inputs: {trajectory: arm/trajectory, capture: [explorer/capture, nbv/capture, scanner/capture]}
  - name: arm
    component: components.arm.controller:ArmController
    config: {search_iterations: 200}
    inputs: {goal: [explorer/goal, nbv/goal, scanner/goal], joint_states: sim/joint_states,
             map_info: mapper/info, map_updates: mapper/updates,
             fine_info: mapper/fine_info, fine_updates: mapper/fine_updates}
  - name: mapper
    component: components.mapping.node:Mapper
    config: {dense_from_stage: scan, resolution_m: 0.1, carve_margin_m: 0.1, fine: {box: *target, resolution_m: 0.04}}
    inputs: {capture: sim/captures, stage: sequencer/stage}
  - name: sequencer
    component: components.sequencer.node:StageSequencer
    config: {stages: [explore, nbv, segment, scan, geometry, register]}
    inputs: {status: [explorer/status, nbv/status, segmenter/status, scanner/status, geometry/status,
                      registrar/status]}
  - name: explorer
    component: components.exploration.node:Explorer
    config: {max_views: 12, speed_scale: 1.0, min_cluster_voxels: 5,
             travel_posture: [0.0, -0.2, 0.3, 1.5708, 1.2, 0.0]}
    inputs: {stage: sequencer/stage, result: arm/result, captures: sim/captures, map_info: mapper/info,
             map_updates: mapper/updates, map_stats: mapper/stats}
  - name: nbv
    component: components.nbv.node:NextBestView
    config: {target: *target, views: 3, max_views: 3, candidates: 60, speed_scale: 1.0}
    inputs: {stage: sequencer/stage, result: arm/result, captures: sim/captures, map_info: mapper/fine_info,
             map_updates: mapper/fine_updates, map_stats: mapper/fine_stats,
             obstacles_info: mapper/info, obstacles_updates: mapper/updates}
  - name: segmenter
    component: components.segmentation.node:Segmenter
    config: {target: *target, rule: {min_area_m2: 0.5}}
    inputs: {stage: sequencer/stage, map_info: mapper/fine_info, map_updates: mapper/fine_updates}
  - name: scanner
    component: components.scanning.node:Scanner
    config: {standoff_m: 0.8, speed_scale: 1.0, max_views: 6, gap_rounds: 1, max_gap_views: 2}
    inputs: {stage: sequencer/stage, patches: segmenter/patches, dense: mapper/dense, result: arm/result,
             captures: sim/captures,
             map_info: mapper/info, map_updates: mapper/updates, map_stats: mapper/stats,
             fine_info: mapper/fine_info, fine_updates: mapper/fine_updates}
  - name: geometry
    component: components.geometry.node:GeometryDetector
    config: {threshold_mm: 10.0, expected_angle_deg: 90.0}
    inputs: {stage: sequencer/stage, patches: segmenter/patches, dense: mapper/dense}
  - name: registrar
    component: components.registration.node:Registrar
    config: {geometry_every_px: 1}  # the D415 at a quarter of its resolution: every pixel
    inputs: {capture: sim/captures, stage: sequencer/stage, geometry: geometry/report, flatness: geometry/flatness,
             patches: segmenter/patches}
