# Screws, small and fast, for the tests (and a quick look): the fixed sweep of leg B at 0.5 m, the
# screw detector (Hough + CNN) on every D415 frame, merged across views, then the laser check of
# each screw found (loose / recessed / ok). The wall has two loose and two recessed screws. Last,
# the registrar: the overview Kinect frame is its site model, the D415 frames its local model
# (frame after frame by ICP), CICP between them, and the world-locked defect map; the laser
# cross-line then points at each defect in turn. Two surveyed targets on the floor (site.control_points),
# each seen from three postures after the overview, tie the robot's self-calibration to the site frame.
name: screws_small
description: sweep of leg B, screw detection, laser check of each screw, registration (lockstep)
seed: 7
stop_when: [sequencer]
duration_s: 1200
heartbeat_timeout_s: 30
clock: {provider: sim, real_time_factor: null, lockstep: true}
scene: {room: {obstacles: 0}, screws: {loose: 2, recessed: 2}}
site:
  bounds: {min_m: [-1.0, -1.5, 0.0], max_m: [6.8, 3.3, 2.9]}
  floor_z_m: 0.0
  track: {length_m: 5.8}
  nominal_surfaces:
    - {id: wall_a, start_m: [2.1, 1.6], end_m: [3.6, 1.6], height_m: 1.98}
    - {id: wall_b, start_m: [3.6, 1.6], end_m: [3.6, 0.855], height_m: 1.98}
  control_points:             # surveyed targets on the floor (their printed centres, 0.5 mm up)
    - {id: cp_a, position_m: [2.85, 1.15, 0.0005], sigma_mm: 0.1}
    - {id: cp_b, position_m: [3.2, 1.0, 0.0005], sigma_mm: 0.1}
robot: {}
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {d415_scale: 0.5, observable_poses: 0}
    inputs: {trajectory: arm/trajectory, capture: [sweep/capture, screw_check/capture, highlight/capture]}
  - name: arm
    component: components.arm.controller:ArmController
    inputs: {goal: [sweep/goal, screw_check/goal, highlight/goal], joint_states: sim/joint_states}
  - name: sequencer
    component: components.sequencer.node:StageSequencer
    config: {stages: [scan, screws, register, highlight]}
    inputs: {status: [sweep/status, screw_check/status, registrar/status, highlight/status]}
  - name: sweep
    component: components.sweep.node:Sweep
    config: {faces: [wall_b], rows: 6, columns_per_metre: 2.7, overview: true, speed_scale: 1.0,
             survey_views: [[0.0, 0.15, 0.45, 0.0], [0.12, 0.2, 0.5, 90.0], [-0.1, 0.1, 0.55, -90.0]]}
    inputs: {stage: sequencer/stage, result: arm/result, captures: sim/captures}
  - name: survey
    component: components.survey.node:SurveyFinder
    inputs: {capture: sim/captures}
  - name: screws
    component: components.screws.node:ScrewDetector
    inputs: {capture: sim/captures}
  - name: screw_check
    component: components.screws.checker:ScrewChecker
    config: {speed_scale: 1.0}
    inputs: {stage: sequencer/stage, detections: screws/screws, result: arm/result, captures: sim/captures}
  - name: registrar
    component: components.registration.node:Registrar
    config: {site_stage: scan, from_stage: scan}   # the sweep's overview Kinect frame is the site model
    inputs: {capture: sim/captures, stage: sequencer/stage, screws: screws/screws,
             checked_screws: screw_check/screws, screw_frames: screws/frame, control_points: survey/sightings}
  - name: highlight
    component: components.highlight.node:Highlighter
    config: {speed_scale: 1.0}
    inputs: {stage: sequencer/stage, defects: registrar/defects, result: arm/result, captures: sim/captures}
