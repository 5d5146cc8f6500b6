"""Error hierarchy: library code raises these; the CLI and the nodes report them."""


class Super4DRError(Exception):
    """Base class of every error raised by Super4DR."""


class ConfigError(Super4DRError):
    """A configuration value is missing, of the wrong type or out of range."""


class AdapterError(Super4DRError):
    """A ROS message cannot be converted (malformed or unsupported)."""


class BagError(Super4DRError):
    """A recording cannot be opened, read or written."""


class TrajectoryFormatError(Super4DRError):
    """A trajectory file (TUM, KITTI) cannot be parsed."""


class EvaluationError(Super4DRError):
    """Metrics cannot be computed for the given trajectories."""


class OdometryError(Super4DRError):
    """The odometry cannot process a scan."""
