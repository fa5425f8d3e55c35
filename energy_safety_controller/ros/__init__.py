"""The ROS 2 side: thin nodes that convert messages and call the core (the only modules importing rclpy)."""
