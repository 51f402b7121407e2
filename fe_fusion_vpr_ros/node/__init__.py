"""The rclpy layer: thin nodes that wire topics to the ROS-free core."""
