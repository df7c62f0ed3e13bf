# Parameters of the camcal node (ros2 run camcal_ros camcal_node --ros-args --params-file camcal.yaml)
# and of `camcal calibrate BAG.mcap --params camcal.yaml`.
# Every parameter is listed here, with its default from camcal_ros/core/config.py (a test
# keeps the two equal); `camcal synth` writes recordings that fit them. The node-only
# parameters at the end are read by the node and ignored (but checked) by the offline CLI.
# Units: metres, seconds, pixels.
# Keyed '/**' (every node): a node renamed at launch (-r __node:=camcal_left) still gets it.
/**:
  ros__parameters:
    image_topic: /camera/image_raw      # sensor_msgs/Image
    pose_topic: /target_pose            # geometry_msgs/PoseStamped of the tracked target (known_pose mode)
    mode: known_pose                    # known_pose: poses from motion capture; planar: poses estimated per view
    target:
      pattern: chessboard               # chessboard | charuco | circles | acircles | circle_grid_marked
      cols: 9                           # inner corners per row (ChArUco: squares)
      rows: 6                           # inner corners per column (ChArUco: squares)
      square_size: 0.025                # square side / circle spacing, metres
      marker_size: 0.0                  # ChArUco marker side, metres
      dictionary: ''                    # ChArUco dictionary by name (DICT_5X5_100) or OpenCV id ('5')
      legacy_pattern: false             # ChArUco board of OpenCV < 4.6 or calib.io (top-left square white)
      search_max_side: 640              # longer side of the image the target is searched in, px; 0: full resolution
    model: plumb_bob                    # none | plumb_bob | rational_polynomial | equidistant
    fix: [skew]                         # parameters held fixed (fx fy cx cy skew, or the model's k1 k2 p1 p2 k3 ...)
    pose_sync_tolerance_s: 0.05         # both poses bracketing an image must be this close to its stamp
    pending_timeout_s: 1.0              # how long an image waits for a later pose
    no_pose_warning_s: 5.0              # known_pose mode: say so after this long without poses
    pose_time_offset_s: 0.0             # known_pose: pose stamps run this much later than the images' (s);
                                        # subtracted from each pose stamp (~/status pose_lag_s estimates it)
    rig_sync_tolerance_s: 0.005         # camera rigs: frames of different cameras within this (s) are one rig view
    gates:
      max_rms_px: 1.0                   # RMS reprojection error, pixels per 2-D point
      max_rel_std_f: 0.01               # 1-sigma of fx, fy relative to their value
      min_coverage: 0.6                 # fraction of the image grid cells hit by corners
      min_views: 10
      max_baseline_std_mm: 1.0          # rigs: 1-sigma of each baseline from the first camera, mm; 0: off
    selection:
      min_sharpness: 0.2                # 1 / edge width in px (in focus: 0.5-1); 0 disables
      max_motion_px: 2.0                # a view needs mean corner motion since the previous detection below this
      motion_window_s: 0.5              # ... and that detection this recent (> frame interval); 0 disables
      min_view_difference: 0.15         # L1 distance in (x, y, size, skew) to every accepted view
      min_pose_translation_m: 0.02      # known_pose: a pose closer than this ...
      min_pose_rotation_deg: 2.0        # ... and this to an accepted one is a duplicate
      min_points: 6                     # fewest detected points per view
      max_views: 200
    check:                              # ~/check: drift check of the views since the last ~/reset
      alpha: 0.01                       # family-wise false-alarm level (Holm), in (0, 1)
      min_views: 4                      # fewer views: cannot tell
      noise_tolerance: 1.25             # corner noise up to 1.25x the calibration's is not drift
    output_dir: ''                      # every file is written inside this directory (~ expanded); '': ~/.ros/camcal/<camera_name>
    camera_name: camera                 # camera_name in the written YAML
    queue_size: 5                       # frames waiting for detection (oldest dropped when full)
    optical_frame: ''                   # CameraInfo frame_id; empty: the image header's
    world_frame: ''                     # frame of the poses; empty: the first pose's header
    estimate_target_offset: false       # known_pose: also estimate T_tracked_target
    camera_mount: static                # static (eye-to-hand) | tracked (eye-in-hand: camera on tracked_frame)
    trust_poses: true                   # known_pose: fuse the tracked poses (true) or average per-view poses
    pose_noise: auto                    # known_pose: tracked-pose noise auto (estimated) | fixed | exact
    pose_sigma_m: 0.0                   # pose_noise fixed: 1-sigma per axis of the tracked position, metres
    pose_sigma_deg: 0.0                 # pose_noise fixed: 1-sigma per axis of the tracked orientation, degrees
    pose_noise_expected_m: 0.001        # pose_noise auto: the tracker's spec (1-sigma per axis); an estimate over
    pose_noise_expected_deg: 0.1        # twice it is a warning (model error hiding as pose noise); 0: no check
    robust_loss: none                   # solver loss per point: none | huber | cauchy
    robust_scale_px: 1.0                # scale of the robust loss, pixels
    outlier_k_sigma: 5.0                # reject points beyond k x the robust noise; a view losing half
                                        # its points (a wrong pose) is left out and reported; 0: off
    resume: false                       # start from the journal in output_dir (else observations.npz)

    # --- node only (camcal_node) --------------------------------------------------------
    image_transport: raw                # raw: sensor_msgs/Image; compressed: <image_topic>/compressed
    image_reliability: auto             # image QoS: auto (reliable if every publisher is, else best_effort,
                                        # as rosbag2 records) | best_effort (matches every publisher) | reliable
    pose_type: PoseStamped              # PoseStamped | TransformStamped on pose_topic | tf (/tf, /tf_static)
    pose_reliability: auto              # pose QoS: auto | best_effort | reliable
    camera_info_topic: ''               # the driver's CameraInfo, reported in ~/status; empty: none
    calibration_url: ''                 # published at start if present: file:///x.yaml, package://pkg/x.yaml
                                        # (${NAME}, ${ROS_HOME}); an unreadable file is reported, skipped
    set_camera_info_service: /camera/set_camera_info   # called by /camcal/commit
    commit_timeout_s: 5.0               # how long /camcal/commit waits for the driver (settable at run time)
    status_period_s: 1.0                # ~/status period, seconds (also published on every accepted view)
    rectify_alpha: 0.0                  # P of CameraInfo: 0 only valid pixels .. 1 every source pixel
    tracked_frame: ''                   # TF name of the tracked body (pose_type tf: required); empty: child_frame_id
    target_frame: calibration_target    # TF name of the target (T_tracked_target, estimate_target_offset)
    image_topics: []                    # camera rig: one image topic per camera (camera 0 the rig frame); []: image_topic
    camera_names: []                    # camera rig: names (~/<name>/camera_info); []: each topic's namespace
    set_camera_info_services: []        # camera rig: each driver's SetCameraInfo; []: /<name>/set_camera_info
    publish_tf: true                    # calibrated transforms on /tf_static (false: ~/extrinsic only)
    tf_child_frame: ""                  # e.g. camera_link: publish world (or tracked) -> camera_link, composed
                                        #   with the URDF's camera_link -> optical from /tf_static; "": optical
    journal: true                       # append accepted views to output_dir/journal_NNNN.mcap (resume)
