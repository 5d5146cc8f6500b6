"""Radar odometry: the RadarOdometry facade, its config, the geometric estimator and Doppler ego-velocity."""

from super4dr_core.odometry.config import DopplerConfig, OdometryConfig, PreprocessConfig, RegistrationConfig
from super4dr_core.odometry.doppler import EgoVelocity, estimate_ego_velocity
from super4dr_core.odometry.estimator import OdometryStep, RadarOdometry

__all__ = [
    "DopplerConfig",
    "EgoVelocity",
    "OdometryConfig",
    "OdometryStep",
    "PreprocessConfig",
    "RadarOdometry",
    "RegistrationConfig",
    "estimate_ego_velocity",
]
