# The whole inspection: missions/explore.yaml's three stages and detectors, plus the surface
# anomalies on a close scan (the robot knowing only its site):
#   1. explore the unknown room (frontiers, I_f), 2. reconstruct the mockup's volume in detail
#   (next-best views by mean entropy), 3. segment it and scan the chosen faces square at 0.5 m.
# Then a close scan at 0.38 m; the detectors: flatness and the corner angle on the dense cloud of
# both scans (more frames over each cell average out each frame's pose error); the surface anomalies
# on the close scan (discoloration, cracks, volumetric defects; Dempster-Shafer fusion);
# screws (Hough + CNN on every D415 frame of both scans) and their laser check. Last the registrar
# (frames onto the local model by ICP, the local model onto the stage-1 site model by CICP, the
# world-locked defect map, its self-calibration tied to two surveyed control points on the floor
# that the scanner looks at first) and the laser highlight of every defect. `qam run` writes report.json /
# report.html; `qam evaluate recordings/latest` compares everything with the truth. Coverage alone:
#   python -m components.evaluate.coverage recordings/latest
#   python -m components.evaluate.anomalies recordings/latest
name: inspect
description: the whole inspection - stages 1 -> 2 -> 3, close scan, geometry, surface anomalies, screws (lockstep)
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
  control_points:             # surveyed targets on the floor before the mockup (printed centres, 0.5 mm up)
    - {id: cp_a, position_m: [3.05, 1.15, 0.0005], sigma_mm: 0.1}
    - {id: cp_b, position_m: [3.25, 0.95, 0.0005], sigma_mm: 0.1}
defs:
  target: &target {min_m: [1.9, 0.7, 0.0], max_m: [3.8, 1.8, 2.1]}   # stage 2 volume: around the mockup
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {d415_scale: 0.5, joint_state_hz: 25, initial_joints: [0.5, 0.0, -0.2, 0.3, 1.5708, 1.2, 0.0]}
    inputs: {trajectory: arm/trajectory, capture: [explorer/capture, nbv/capture, scanner/capture, screw_check/capture,
                                                   close_scanner/capture, highlight/capture]}
  - name: arm
    component: components.arm.controller:ArmController
    inputs: {goal: [explorer/goal, nbv/goal, scanner/goal, screw_check/goal, close_scanner/goal, highlight/goal],
             joint_states: sim/joint_states,
             map_info: mapper/info, map_updates: mapper/updates,
             fine_info: mapper/fine_info, fine_updates: mapper/fine_updates}
  - name: mapper
    component: components.mapping.node:Mapper
    config: {dense_from_stage: scan, carve_margin_m: 0.08, fine: {box: *target, resolution_m: 0.02}}
    inputs: {capture: sim/captures, stage: sequencer/stage}
  - name: sequencer
    component: components.sequencer.node:StageSequencer
    config: {stages: [explore, nbv, segment, scan, close_scan, geometry, anomalies, screws, register, highlight]}
    inputs: {status: [explorer/status, nbv/status, segmenter/status, scanner/status, geometry/status,
                      screw_check/status, close_scanner/status, anomalies/status, registrar/status,
                      highlight/status]}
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
    # the control points, each seen from three postures before the tiles: (dx, dy, height m, yaw deg)
    config: {speed_scale: 1.0, survey_views: [[0.0, 0.15, 0.45, 0.0], [0.12, 0.2, 0.5, 90.0], [-0.1, 0.1, 0.55, -90.0]]}
    inputs: {stage: sequencer/stage, patches: segmenter/patches, dense: mapper/dense, result: arm/result,
             captures: sim/captures,
             map_info: mapper/info, map_updates: mapper/updates, map_stats: mapper/stats,
             fine_info: mapper/fine_info, fine_updates: mapper/fine_updates}
  - name: geometry
    component: components.geometry.node:GeometryDetector
    config: {threshold_mm: 10.0, expected_angle_deg: 90.0}
    inputs: {stage: sequencer/stage, patches: segmenter/patches, dense: mapper/dense}
  - name: survey
    component: components.survey.node:SurveyFinder
    inputs: {capture: sim/captures}
  - name: screws
    component: components.screws.node:ScrewDetector
    inputs: {capture: sim/captures}
  - name: screw_check
    component: components.screws.checker:ScrewChecker
    config: {speed_scale: 1.0}
    inputs: {stage: sequencer/stage, detections: screws/screws, patches: segmenter/patches, result: arm/result,
             captures: sim/captures}
  - name: close_scanner
    component: components.scanning.node:CloseScanner
    config: {speed_scale: 1.0}
    inputs: {stage: sequencer/stage, patches: segmenter/patches, result: arm/result, captures: sim/captures,
             map_info: mapper/info, map_updates: mapper/updates, map_stats: mapper/stats,
             fine_info: mapper/fine_info, fine_updates: mapper/fine_updates}
  - name: anomalies
    component: components.anomalies.node:AnomalyDetector
    inputs: {capture: sim/captures, stage: sequencer/stage, patches: segmenter/patches}
  - name: registrar
    component: components.registration.node:Registrar
    inputs: {capture: sim/captures, stage: sequencer/stage, screws: screws/screws, checked_screws: screw_check/screws,
             screw_frames: screws/frame, anomalies: anomalies/anomalies, geometry: geometry/report,
             flatness: geometry/flatness, patches: segmenter/patches, control_points: survey/sightings}
  - name: highlight
    component: components.highlight.node:Highlighter
    config: {speed_scale: 1.0}
    inputs: {stage: sequencer/stage, defects: registrar/defects, anomalies: registrar/anomalies,
             patches: segmenter/patches, result: arm/result, captures: sim/captures}
