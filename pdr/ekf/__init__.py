"""ZUPT-aided strapdown EKF for foot-mounted IMU arrays: a baseline and the smoother's start."""

from pdr.ekf.filter import EkfConfig, EkfResult, combine_sensors, ekf_trajectory, run_ekf

__all__ = ["EkfConfig", "EkfResult", "combine_sensors", "ekf_trajectory", "run_ekf"]
