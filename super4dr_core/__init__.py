"""Super4DR core: pure Python/numpy (never imports rclpy or ROS message packages)."""

__version__ = "0.1.0"
