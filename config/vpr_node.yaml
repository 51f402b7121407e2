# Parameters of vpr_node (ros2 run fe_fusion_vpr_ros vpr_node --ros-args --params-file ...)
vpr_node:
  ros__parameters:
    image_topic: /dvs/image_raw
    event_topic: /dvs/events
