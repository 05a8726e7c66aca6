# A real cell: UR5 (CB3) over ur-rtde, Robotiq 2F-85 on the URCap socket, two RealSense D435i.
# Copy this file, edit the serials, hosts, calibration paths and poses, then check it with
#   handover doctor --config my_cell.yaml
# Units: m, s, rad, Hz, m/s, m/s^2, m/s^3 unless a key says otherwise. Poses are UR pose vectors
# [x, y, z, rx, ry, rz] (m, axis-angle rad) of the TCP in the robot base frame, as the pendant shows.

run:
  trials: 1                      # handovers per `handover run` (count)
  out_dir: runs                  # parent folder of the run folders (path)
  seed: 0                        # seed of everything random (int)
  log_level: INFO                # DEBUG | INFO | WARNING | ERROR
  blas_threads: 1                # threads of numpy's BLAS while running; null: one per core (count)

task:
  standoff_m: 0.15               # standoff back from the grasp along its approach axis (m; the paper: 0.15)
  no_object_timeout_s: 10.0      # abort with no valid hand-object pair for this long (s; the paper: 10)
  target_max_age_s: 0.3          # an older perception result never moves the arm; it holds (s)
  stale_timeout_s: 3.0           # holding on stale perception this long aborts (s)
  grasp_pos_tol_m: 0.012         # close the gripper within this distance of the grasp (m)
  grasp_rot_tol_rad: 0.15        # ... and within this angle of it (rad)
  reach_pos_tol_m: 0.02          # a move has arrived within this distance (m)
  reach_rot_tol_rad: 0.15        # ... and within this angle (rad)
  stable_speed_mps: 0.08         # the target is stable below this speed (m/s) ...
  stable_time_s: 0.3             # ... for this long; then the grasp starts (s)
  max_grasp_retries: 2           # re-tries after the gripper closed on nothing (count)
  withdraw_m: 0.15               # object this much farther than its nearest: withdrawn, back off (m)
  approach_timeout_s: 15.0       # approach (and standoff) time limit (s)
  grasp_timeout_s: 8.0           # grasping time limit (s)
  move_timeout_s: 15.0           # retract, deliver and home time limit each (s)
  trial_timeout_s: 60.0          # a whole trial's time limit, waiting to release (s)
  delivery_pose: [0.45, -0.45, 0.20, 0.0, 3.1416, 0.0]   # where the object is put down (UR pose vector)
  keep_grasp_orientation: true   # deliver with the orientation it was grasped in (only the position above is used)
  place_clearance_m: 0.005       # put the object's lowest reconstructed point this far above the table (m)
  place_contact_force_n: 5.0     # guarded set-down: open when the table pushes back by this (N; 0: open above). A CB3's TCP force estimate is noisy: 10-15 N there
  place_search_m: 0.04           # how far below the reconstructed foot's table contact the set-down may search for the table (m)
  place_speed_factor: 0.2        # the set-down descent and the first backout_slow_m of backing out, as a fraction of control.limits.max_speed_mps
  backout_slow_m: 0.05           # after letting go, the first this far back along the approach axis is slow (m; the pads' length)
  table_z_m: 0.0                 # table top height in the base frame (m)
  home_pose: [0.45, 0.0, 0.40, 1.2092, 1.2092, 1.2092]   # where the arm waits and returns to (UR pose vector)
  retract_lift_m: 0.05           # the retract goes back to the standoff and up by this (m)
  retract_blend_m: 0.05          # the carry takes over this close to the retract's end (m), without braking there
  standoff_blend_m: 0.04         # the grasp approach takes over this close to the standoff (m) when the target is already stable
  tick_hz: 50.0                  # decision rate of the state machine (Hz)

cameras:
  type: realsense                # realsense | recording | scripted | sim (each type has only its own keys)
  views:
    - name: left                 # view name (used in logs and records)
      serial: "012345678901"     # RealSense serial number (string; `rs-enumerate-devices -s`)
      width: 1280                # colour width (px): 1280 or 640
      height: 720                # colour height (px): 720 or 480
      fps: 30.0                  # frame rate (Hz)
      depth: false               # also stream aligned depth, for the depth baseline (bool)
      calibration: calib/left.yaml   # K, dist, width, height, T_base_cam from calibrate-handeye (path)
      roi: []                    # hand search region [x0, y0, x1, y1] (px); empty: whole image
      background: ''             # empty-cell plate from `handover record --background` (path); empty: none
    - name: right                # view name
      serial: "012345678902"     # RealSense serial number (string)
      width: 1280                # colour width (px)
      height: 720                # colour height (px)
      fps: 30.0                  # frame rate (Hz)
      depth: false               # aligned depth (bool)
      calibration: calib/right.yaml  # calibration file (path)
      roi: []                    # hand search region (px)
      background: ''             # background plate (path)
  sync_tolerance_s: 0.02         # views' capture times may differ by this much to pair (s)
  frame_timeout_s: 2.0           # no frame for this long: hardware fault (s)
  record_format: mp4             # what `handover record` writes: mp4 | png | jpg
  reconnect_attempts: 5          # a RealSense that drops off USB is re-opened this often (count)
  reconnect_wait_s: 1.0          # between re-open attempts (s)
  # type recording (a recording played back; views then have no serial or depth) instead has:
  # recording: ''                  # recording folder or file, for cameras.type recording (path)
  # playback_speed: 1.0            # recording playback speed (x real time; dry runs ignore it)
  # strict_recording: false        # a recording's bad frame ends the run (exit 2) instead of being skipped (bool)

perception:
  type: rgb                      # rgb (MediaPipe + segmentation) | sim | scripted
  triangulation:
    max_reprojection_px: 5.0     # object centroid reprojection error allowed per view (px; the paper: 5)
  hand:
    type: mediapipe              # mediapipe (models in the wheel)
    model_complexity: 0          # MediaPipe Hands model: 0 lite, 1 full
    min_detection_confidence: 0.5    # MediaPipe palm detection threshold (0-1)
    min_tracking_confidence: 0.5     # hand presence below which the tracked landmarks are dropped (0-1)
    max_hands: 1                 # hands to detect per view (count)
    prefer: any                  # which hand holds the object: any | left | right
    mirrored_input: false        # the images are mirrored (bool)
    track_region_scale: 2.3      # tracked landmark region, in the landmarks' extent (x; MediaPipe's 2.0)
    crop_scale: 3.0              # search crop around the last hand, in hand sizes (x)
    min_crop_px: 192             # smallest search crop side (px)
    track_frames: 5              # frames a crop search follows a lost hand (count)
    full_frame: true             # also search the whole frame when the crop fails (bool)
    tiles_per_frame: 1           # tiles searched per frame when nothing is tracked (count)
    tile_px: 400                 # tile side (px)
    epipolar_crops_per_frame: 3  # crops along the epipolar line of a hand another view sees (count)
    epipolar_depth_m: [0.3, 3.0] # depths searched along that line, from the seeing camera (m)
    search_every_frames: 1       # while a lost hand's crop is kept, the wide search every n frames (count)
    parallel_views: true         # each view's hand and person map on its own thread, the views at once (bool; README)
    finger_width_ratio: 0.22     # finger capsule width, in palm widths (x)
    thumb_width_ratio: 0.26      # thumb capsule width, in palm widths (x)
    palm_margin_ratio: 0.05      # palm polygon margin, in palm widths (x)
    max_landmark_reprojection_px: 12.0   # triangulated landmarks farther than this are dropped (px)
    max_wrist_disagreement_m: 0.10   # a view's PnP wrist this far from the triangulated one is reported, not used (m)
  object:
    type: cues                   # cues (no weights) | grabcut (no weights) | fastsam (weights) | doh100 (weights)
    search_scale: 2.2            # object search box around the hand, in hand sizes (x)
    grabcut_iterations: 2        # GrabCut iterations (count)
    work_px: 128                 # GrabCut works on crops this size (px)
    min_area_ratio: 0.03         # object mask smaller than this x hand area: not found (x)
    max_area_ratio: 8.0          # ... larger than this: not found (x)
    cue_ring: true               # type cues: candidates in a ring all round the hand (off: beyond the fingertips)
    cue_grabcut: false           # GrabCut refines the candidates (measured worse, README)
    cue_skin: true               # the hand is its skin-coloured pixels round the landmark silhouette
    cue_person: true             # MediaPipe selfie segmentation rules out the room
    cue_background: true         # the background plate rules out the static cell
    cue_robot: true              # the gripper, projected from the measured pose, is never the object (live)
    cue_stereo: true             # the candidate pair is chosen across the views
    cue_tracking: true           # the object's place relative to the hand is carried over
    person_every_frames: 2       # selfie segmentation per view every n frames (count)
    person_min_prob: 0.15        # person probability below this is the room (0-1)
    background_diff: 12.0        # difference from the plate that counts as a change (8-bit)
    track_frames: 10             # a lost object's place is kept this many frames (count)
    max_candidates: 4            # object candidates per view (count)
    object_size_m: [0.025, 0.22] # a held object's equivalent diameter (m)
    # type grabcut has search_scale, grabcut_iterations, work_px and the area ratios only;
    # type fastsam: those but the GrabCut keys, plus weights, device and the fastsam_* keys below;
    # type doh100: all of those, plus fastsam_weights and the doh100_* keys:
    # weights: ''                  # FastSAM / 100DOH (faster_rcnn_1_8_132028.pth) weights file (path)
    # device: cpu                  # cpu | cuda
    # fastsam_imgsz: 640           # FastSAM input size (px)
    # fastsam_conf: 0.4            # FastSAM confidence threshold (0-1)
    # fastsam_iou: 0.9             # FastSAM NMS IoU (0-1)
    # fastsam_weights: ''          # doh100: FastSAM checkpoint for the mask in the detected box; empty: GrabCut (path)
    # doh100_short_side_px: 600    # doh100 input: short side scaled to this (px)
    # doh100_max_side_px: 1000     # ... long side at most this (px)
    # doh100_hand_thresh: 0.5      # doh100 hand score threshold (0-1)
    # doh100_object_thresh: 0.5    # doh100 object score threshold (0-1)
    # doh100_nms_iou: 0.3          # doh100 NMS IoU per class (0-1)
    # doh100_proposals: 300        # doh100 RPN proposals scored per image (count; fewer: faster on a CPU)
    # doh100_min_hand_iou: 0.2     # the 100DOH hand must overlap MediaPipe's hand box this much (IoU)
  reconstruction:
    type: visual_hull            # visual_hull | depth | stereoho
    cube_m: 0.52                 # grid side centred on the wrist (m; the reference: 0.52)
    voxel_m: 0.01                # voxel size (m)
    keep_quality: 2.1            # keep a reconstruction at this summed IoU or when it beats the kept one
    reset_after_failures: 10     # forget the kept reconstruction after this many failures (count)
    occlusion_aware: true        # an object (hand) voxel needs its own mask in one view only (bool)
    min_points: 10               # fewer points: no reconstruction (count)
    background: true             # reconstruct on a thread of its own; targets keep the camera rate (bool)
    depth_min_m: 0.1             # depth baseline and carving: nearest depth used (m)
    depth_max_m: 3.0             # depth baseline and carving: farthest depth used (m)
    depth_carving: true          # visual hull: carve free space in front of depth hits on hand/object (bool)
    depth_carve_margin_m: 0.011  # ... this far in front of the reading (m; more: thicker hull, less: noise erodes it)
    # type depth has the keys above but occlusion_aware and the depth_carv* ones; type stereoho has
    # cube_m, voxel_m, keep_quality, reset_after_failures, min_points and background, plus:
    # weights: ''                  # StereoHO checkpoint (path)
    # device: cpu                  # cpu | cuda
    # stereoho:                    # type stereoho; the checkpoint carries its own sizes and must agree
    #   grid: 128                  # T-SDF resolution per side (voxels)
    #   patch: 16                  # voxels per patch side (latent cells = grid / patch)
    #   truncation_m: 0.02         # T-SDF truncation (m)
    #   codebook_size: 256         # codes per codebook, C (the paper: 512)
    #   embed_dim: 128             # code size, S
    #   vqvae_channels: 64         # widest 3D conv of the patch encoder and decoder (channels)
    #   backbone_width: 64         # ResNet-18 base width (64: loads ImageNet weights)
    #   crop_px: 256               # square 4-channel crops: masked RGB + object mask (px)
    #   crop_pad: 1.3              # crop side = this x the hand+object box's longer side (x)
    #   head_channels: 128         # 3D prediction head width (channels)
    #   head_blocks: 2             # 3D residual blocks per head (count)
    #   head_attention: true       # one self-attention block over the latent cells (bool)
    #   query_grid: 40             # T-SDF sampled on this many points per side at inference (count)
    #   surface_m: 0.01            # |T-SDF| below this is surface (m; the paper: 1 cm)
    #   dtype: float32             # float32 | bfloat16 | float16 (CUDA autocast)
    #   max_points: 0              # points per part kept after the threshold; 0: all (count)
  grasps:
    num_candidates: 200          # grasp candidates per plan (count; the paper: 200)
    max_width_m: 0.085           # gripper opening (m; Robotiq 2F-85)
    width_margin_m: 0.01         # opening left over around the object (m)
    friction_coeff: 0.5          # friction coefficient of the finger pads (-)
    finger_depth_m: 0.04         # finger length (m)
    grasp_depth_m: 0.01          # contacts this far behind the fingertips (m)
    finger_width_m: 0.022        # finger pad width (m)
    palm_width_m: 0.04           # palm width across the fingers' travel (m)
    clearance_half_x_m: 0.065    # hand-clearance box half size along the closing axis (m): the open fingers and 10 mm beyond
    clearance_half_y_m: 0.021    # ... half size across the fingers (m): the 22 mm pads and 10 mm either side
    clearance_z_min_m: -0.15     # ... from this far behind the fingertips along the approach (m)
    clearance_z_max_m: 0.02      # ... to this far ahead of the fingertips (m)
    require_hand_points: true    # no hand points: plan nothing (bool)
    sample_factor: 4             # contact samples per candidate (x)
    approach_samples: 8          # approach axes tried around each closing axis (count)
    normal_neighbours: 12        # points per normal estimate (count)
    contact_radius_m: 0.005      # antipodal contact search radius (m)
    min_object_points: 10        # fewer object points: plan nothing (count)
    seed: 0                      # sampler seed (int)
    weight_antipodal: 0.4        # score weight of antipodality (-)
    weight_width: 0.2            # score weight of the width margin (-)
    weight_centre: 0.2           # score weight of centring (-)
    weight_approach: 0.2         # score weight of approaching from the robot side (-)
    approach_max_angle_rad: 0.8  # approach at most this far from the robot-side direction (rad)
    rotation_weight_m_per_rad: 0.05  # grasp selection: metres a radian of rotation counts as (m/rad)
    hysteresis_m: 0.02           # switch grasps only when better by this (m)
    hand_distance_weight: 2.0    # ... and a metre between the clearance box and the hand, up to the cap, counts as this many metres less travel (-)
    hand_distance_cap_m: 0.05    # ... up to this (m; larger steered to tilted grasps across a cup)
    score_weight_m: 0.1          # ... and a planner score 1 below the best counts as this much more travel (m)
    velocity_window_s: 0.25      # the grasp's velocity (the grasp approach moves the pose seen on by it): fit to the wrist poses of this window (s; 0: none)
    velocity_max_mps: 1.0        # ... clipped to this speed (m/s)

robot:
  type: ur_rtde                  # ur_rtde | sim
  model: ur5                     # ur5 | ur5e (DH parameters for IK and the simulator)
  host: 192.168.1.102            # robot IP address
  controller: auto               # auto (from the PolyScope version) | cb3 (125 Hz) | e_series (500 Hz)
  rate_hz: null                  # control rate (Hz); null: the controller's own
  tcp_offset_m: 0.174            # flange to the point between the fingertips (m)
  servo_lookahead_s: 0.1         # servoL lookahead (s, 0.03-0.2; adds about its own length of lag)
  servo_gain: 300.0              # servoL gain (100-2000)
  connect_timeout_s: 2.0         # budget for all connection attempts (s)
  connect_retries: 3             # connection attempts after the first (count)
  connect_backoff_s: 0.25        # first back-off between attempts, doubled each time (s)
  watchdog_min_hz: 10.0          # robot-side watchdog: stop when our kicks are slower than this (Hz)
  servo_stop_decel_mps2: 10.0    # servoStop deceleration (m/s^2)
  servo_reject_limit: 25         # consecutive rejected servo commands before the link counts as lost (count)
  # type sim (the simulated arm) has model, controller, rate_hz, tcp_offset_m and servo_reject_limit, plus:
  # sim_max_joint_speed_rps: 3.14159   # simulator only: joint speed (rad/s; the datasheet's 180 deg/s)
  # sim_start_joints_rad: [2.543, -2.1407, 2.0189, 0.1218, 0.9722, 0.0]   # simulator only: start joints (rad)

gripper:
  type: robotiq_urcap            # robotiq_urcap | sim
  host: 192.168.1.102            # the robot's IP (the URCap serves the gripper)
  port: 63352                    # URCap socket port
  stroke_m: 0.085                # full opening (m)
  open_pos: 0                    # register position when fully open (0-255, calibrated)
  closed_pos: 230                # register position when fully closed (0-255, calibrated)
  speed: 255                     # finger speed (0-255)
  force: 100                     # grip force (0-255)
  timeout_s: 3.0                 # a move must end within this (s)
  activate_timeout_s: 8.0        # activation must end within this (s)
  connect_timeout_s: 2.0         # socket connect and per-reply time-out (s)
  poll_interval_s: 0.01          # status polling interval during a move (s)
  # type sim (the simulated gripper) has stroke_m and timeout_s, plus:
  # sim_stroke_time_s: 0.6         # simulator only: open-to-closed time (s)

control:
  limits:
    max_speed_mps: 0.6           # top speed of the motions toward a person: approach, grasp, retract (m/s)
    free_space_speed_mps: 1.0    # top speed of the carry and the way home (m/s); the hand zone still caps it near a hand
    max_accel_mps2: 2.5          # Cartesian acceleration limit (m/s^2)
    max_jerk_mps3: 30.0          # Cartesian jerk limit (m/s^3)
    max_angular_speed_rps: 1.5   # rotation speed limit (rad/s)
    max_angular_accel_rps2: 4.0  # rotation acceleration limit (rad/s^2)
    max_angular_jerk_rps3: 40.0  # rotation jerk limit (rad/s^3)
  overrun_factor: 1.5            # a cycle longer than this x the period is an overrun (x)
  settle_speed_mps: 0.005        # settled below this TCP speed (m/s)
  settle_angular_speed_rps: 0.02 # ... and this rotation speed (rad/s)
  spin_s: 0.0005                 # simulator pacing: spin this long before each deadline (s)
  realtime_priority: 50          # SCHED_FIFO priority of the control thread; 0: none (needs CAP_SYS_NICE)
  gil_switch_interval_s: 0.0005  # Python's GIL switch interval while the arm runs (s); null: leave it
  stats_window: 300000           # cycle statistics over the last this many cycles (count)
  event_repeat_s: 1.0            # a repeated safety event is reported at most this often (s)
  stop_timeout_s: 2.0            # on close, brake within the limits for at most this long (s)

safety:
  workspace:
    min_m: [-0.30, -0.70, 0.03]  # workspace box corner, base frame (m); setpoints are clamped inside
    max_m: [0.80, 0.70, 0.90]    # opposite corner (m)
  max_tcp_speed_mps: 1.0         # the envelope: no TCP motion is faster (m/s)
  hand_slow_zone_m: 0.12         # within this of the hand the cap falls ... (m)
  hand_slow_speed_mps: 0.25      # ... from this speed at the zone's edge ... (m/s)
  hand_stop_m: 0.02              # ... to zero here, except for the grasp pose (m)
  setpoint_max_age_s: 0.3        # watchdog: an older tracking setpoint brakes the arm to a stop (s)
  hand_points_max_age_s: 1.0     # hand points older than this are reported stale (kept in use) (s)
  near_hand_speed_mps: 0.05      # the grasp pose creeps in at this speed inside hand_stop_m (m/s)
  hand_brake_decel_mps2: 1.0     # outside the zone, be able to brake to the zone's speed at this (m/s^2)
  hand_max_speed_mps: 2.0        # the hand's measured approach counts up to this (m/s; ISO 13855's hand speed)
  tracking_error_m: 0.15         # measured TCP this far from the command ... (m)
  tracking_error_time_s: 0.5     # ... for this long: the arm is not following, hold (s)

calibration:                     # calibrate-handeye
  board:
    type: charuco                # charuco | chessboard (a chessboard has squares_x, squares_y and square_m only)
    squares_x: 5                 # squares across (count)
    squares_y: 7                 # squares down (count)
    square_m: 0.04               # square side as printed (m; measure it)
    marker_m: 0.03               # ArUco marker side (m)
    dictionary: DICT_4X4_50      # OpenCV dictionary name
    legacy_pattern: false        # boards made with OpenCV < 4.6 (bool)
  move_speed_mps: 0.05           # --auto: moveL speed (m/s)
  move_accel_mps2: 0.2           # --auto: moveL acceleration (m/s^2)
  settle_s: 0.8                  # wait after each move before the sample (s)
  auto_poses: 20                 # --auto: poses visited (count, at least 15)
  rotation_deg: 25.0             # --auto: largest tilt about each tool axis (deg)
  translation_m: 0.1             # --auto: largest shift (m)
  max_joint_step_rad: 1.2        # --auto: refuse a pose that turns a joint more than this (rad)
  still_position_mm: 1.0         # a sample needs the arm still within this (mm) ...
  still_rotation_deg: 0.2        # ... and this (deg)
  min_corners: 8                 # images with fewer board corners are dropped (count)
  min_samples: 5                 # fewer usable samples: no solve (count)
  outlier_position_mm: 5.0       # a sample off by more than this is an outlier (mm)
  outlier_rotation_deg: 2.0      # ... or this (deg)
  outlier_reprojection_px: 2.0   # ... or this (px)
  outlier_median_factor: 3.0     # ... and this many times the median residual (x)
  max_outlier_fraction: 0.3      # more outliers than this fraction: the solve fails (-)
  min_axis_spread_deg: 1.0       # rotations must spread at least this about two axes (deg)
  warn_axis_spread_deg: 5.0      # warn below this spread (deg)
  warn_span_deg: 20.0            # warn when the rotations span less than this (deg)
  holdout_folds: 6               # the refinement is kept only if it predicts held-out images better, over this many folds (count)
  warn_position_sd_mm: 0.5       # warn (with advice) when the camera position's sd along an axis exceeds this (mm)
  warn_rotation_sd_deg: 0.05     # ... or its rotation's sd about an axis exceeds this (deg)
  check_position_mm: 3.0         # check: pass within this (mm) ...
  check_rotation_deg: 0.5        # ... this (deg) ...
  check_reprojection_px: 3.0     # ... and this (px)
  crosscheck_mm: 5.0             # two cameras must agree on the board within this (mm)
  max_age_days: 30.0             # doctor warns about older calibration files (days)
