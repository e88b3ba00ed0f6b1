"""pdr: pedestrian dead reckoning for foot-mounted inertial sensor arrays."""

__version__ = "0.1.0"
