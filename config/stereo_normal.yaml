# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
#
# Default rig: a forward-looking stereo pair on a rover's base_link (REP-103:
# x forward, y left, z up), 12 cm base, 0.8 m above the ground, plus a third
# camera above the pair used for principal-point correction. All centres lie
# in one plane orthogonal to the optical axis, so every pair is normal.
#
# The rig is given once, for every node (rclpy applies the /** section to
# each node started with this file); each node's section holds its own keys.
/**:
  ros__parameters:
    camera_names: [left, right, top]
    cameras:
      left:
        position: [0.30, 0.06, 0.80]        # projection centre, base frame, m
      right:
        position: [0.30, -0.06, 0.80]
      top:
        position: [0.30, 0.0, 0.92]
    optical_axis: [1.0, 0.0, 0.0]           # camera z (forward) in base_link
    image_x_axis: [0.0, -1.0, 0.0]          # camera x (right) in base_link
    triangulation_pair: [left, right]
    normal_tolerance: 0.000001              # |cos| base vs axis

stereo_normal_triangulation:
  ros__parameters:
    base_frame: base_link
    keypoints_rectified: true
    max_epipolar_error_px: 1.0
    min_disparity_px: 0.0
    min_range_m: 0.5                        # closer (depth along the axis) is invalid
    max_range_m: 100.0
    image_margin_px: 1.0                    # keypoints farther outside the image are invalid
    drop_invalid: false
    focal_length_tolerance: 0.001           # relative fx mismatch allowed in a pair
    baseline_tolerance_m: 0.005             # camera-info baseline vs centres: warn beyond
    keypoint_qos_depth: 10
    reference_observations_file: ''
    correction_iterations: 3
    correction_report_file: ''              # full JSON report of ~/correct_principal_points
    # Tracks over every camera (keypoint_tracks -> track_points), covariance,
    # and the principal-point drift monitor on /diagnostics.
    max_track_residual_px: 1.0              # RMS residual per degree of freedom
    publish_covariance: false               # cov_xx ... cov_zz on points and track_points
    pixel_noise_px: 0.3                     # keypoint noise per coordinate, for the covariance
    drift_window_tracks: 5000               # recent tracks of >= 3 views the monitor uses
    drift_warn_px: 1.0                      # warn when an offset exceeds this (3 sigma)
    correction_source: marks                # marks, tracks or both

# The keypoint matcher in front of it (stereo_pipeline.launch.py starts both
# from this file); its rig is the /** section's.
stereo_keypoint_matcher:
  ros__parameters:
    detector: row_search                    # row_search, orb, sift or akaze
    max_features: 2000                      # per image, after grid bucketing
    grid_columns: 8
    grid_rows: 6
    # The row search (left corners found along the right image's rows):
    corner_threshold: 20                    # FAST threshold of its corners
    uniqueness_ratio: 0.5                   # 1 - best < this * (1 - second best correlation)
    search_step_px: 2                       # its correlation patch sampled every 2 px
    # Descriptor matching: detector orb, sift or akaze, and the row search's
    # census descriptors along the top camera's bases (the tracks).
    max_row_difference_px: 1.0              # across the base (|v_left - v_right|), px
    ratio: 0.8                              # Lowe's ratio test
    # Detector orb only:
    orb_levels: 1                           # one scale: a rectified pair has no scale change
    fast_threshold: 12                      # ORB's FAST threshold
    # Every detector:
    min_disparity_px: 0.0                   # u_left - u_right, pixels
    max_disparity_px: 256.0
    cross_check: true                       # mutual best matches only
    subpixel: true                          # patch correlation along the row
    min_correlation: 0.6
    mono16_bit_depth: 16
    sync_queue_size: 10
    image_qos_depth: 5
    keypoint_qos_depth: 10
    # Images are subscribed reliable. For a best-effort camera driver:
    # qos_overrides:
    #   /left/image_rect:
    #     subscription:
    #       reliability: best_effort
    #   /right/image_rect:
    #     subscription:
    #       reliability: best_effort
    # The pair's camera info against the rig: WARN on /diagnostics beyond these.
    focal_length_tolerance: 0.001           # relative fx mismatch of the pair
    baseline_tolerance_m: 0.005             # camera-info baseline vs centres, m
