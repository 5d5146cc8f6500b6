"""ROS 2 shells of Super4DR: odom_node, map_optimizer_node and bag replay."""
