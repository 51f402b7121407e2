# Parameters of vpr_node:
#   ros2 run fe_fusion_vpr_ros vpr_node --ros-args --params-file config/vpr_node.yaml
# Every parameter is listed with its default; `ros2 param describe /vpr_node <name>` explains it.
# Dynamic ones (k, min_similarity, exclude_recent_s, keyframe_interval_s, min_travel_m, verify,
# min_inliers, verify_failed, pose_sigma_m, pose_sigma_rad) may be changed with `ros2 param set`;
# all others are read-only once the node runs.
/**:  # any node name and namespace, so a renamed or namespaced node still reads it
  ros__parameters:
    # wiring
    image_topic: /dvs/image_raw          # sensor_msgs/Image (CompressedImage if it ends with /compressed)
    compressed: false
    event_topic: /dvs/events
    event_msg_type: sensor_msgs/msg/PointCloud2  # or event_camera_msgs/msg/EventPacket, dvs_msgs/msg/EventArray,
                                                 # prophesee_event_msgs/msg/EventArray (if installed)
    odom_topic: ''                       # nav_msgs/Odometry for place positions; '' = none
    camera_info_topic: /dvs/camera_info  # sensor_msgs/CameraInfo: verification intrinsics, image size
    map_frame: map
    diagnostics_period_s: 1.0
    shutdown_save_timeout_s: 8.0         # at shutdown, wait at most this long for the map save (and an index upgrade)
    stale_input_s: 2.0                   # /diagnostics warns when images or events stop this long
    image_queue_depth: 10
    event_queue_depth: 1000              # 1 s of 1 kHz event packets
    # network
    checkpoint: ''                       # trained .pt path, or fe_fusion_general (shipped, simulated worlds); '' = the model below with random weights (UNTRAINED)
    model: fe_fusion
    seed: 0
    optimization: auto                   # auto, eager, fp32_frozen, bf16_frozen, openvino, openvino_bf16
    torch_threads: 0                     # 0 = torch default
    # map
    map_mode: slam                       # localize (fixed map_path) or slam (add every keyframe)
    map_path: ''
    save_map_path: ''                    # slam: saved on shutdown and by the ~/save_map service
    persistent_frames: map,earth,enu     # frames the same in every session; a map in another (odom): renamed/refused
    index_type: exact                    # exact or hnsw for a map built live
    index_upgrade_places: 10000          # slam: rebuilt as index_upgrade_type in the background from here
    index_upgrade_type: hnsw
    # keyframes and queries
    keyframe_interval_s: 1.0
    min_travel_m: 0.0                    # needs odom_topic
    max_pose_gap_s: 1.0                  # positions are interpolated between the poses around an image
    k: 5
    min_similarity: 0.0
    exclude_recent_s: 30.0
    sequence_length: 10                  # rank by sequence matching over the last N keyframes (1 = single)
    sequence_max_gap_s: 10.0             # keyframes further apart in time (or stepping back) start a new sequence
    sequence_band_k: 10                  # sequence line ends come from each recent keyframe's top this-many
    # geometric verification of the top k (ORB + RANSAC)
    verify: true
    min_inliers: 30
    verify_failed: flag                  # flag (kept with verified 0) or drop
    consistency_frames: 3                # consistent = this many consecutive keyframes matched adjacent places
    camera_fx: 0.0                       # > 0: intrinsics from these parameters instead of CameraInfo
    camera_fy: 0.0                       # 0 = camera_fx
    camera_cx: -1.0                      # -1 = image centre
    camera_cy: -1.0
    # the camera optical frame (x right, y down, z forward) in the robot base frame (x forward, y left,
    # z up); the default is a forward-looking camera at the base origin. tf2 is not read: set these.
    camera_to_base_x: 0.0                # m
    camera_to_base_y: 0.0
    camera_to_base_z: 0.0
    camera_to_base_qx: -0.5              # unit quaternion (x, y, z, w); norm off 1 by > 0.001 is refused
    camera_to_base_qy: 0.5
    camera_to_base_qz: -0.5
    camera_to_base_qw: 0.5
    base_frame: ''                       # with tf2_ros (a system ROS install): mounting from tf, base_frame <- image frame
    pose_sigma_m: 5.0                    # localize ~/pose position std. dev. at min_inliers inliers
    pose_sigma_rad: 0.1                  # ... and orientation std. dev.
    # event frames
    window_mode: interval                # interval (since previous image) or fixed
    fixed_window_s: 0.025
    max_latency_s: 0.05
    # hostile or unusual input
    max_image_pixels: 16777216           # compressed images claiming more are rejected before decoding
    # event cameras without frames (event_only model): event frames every this many seconds
    event_frame_period_s: 0.0            # 0 = one event frame per image
    sensor_width: 0                      # needed with event_frame_period_s when events come as point clouds
    sensor_height: 0
    restart_threshold_s: 1.0             # time stepping back this far = a restart (decoder, clock, frames)
