"""ROS 2 nodes: thin adapters over the rvcal_ros core."""
