# Smoother settings for REAL walks of ONE foot-mounted IMU with noisy stance labels
# (pdr.smooth.config.SmootherConfig; every key: docs/configuration.md; unknown keys are an error).
# Use: pdr smooth WALK --config configs/smoother/real-single-imu.yaml, or
#      python -m pdr.bench.datasets pyshoe --config configs/smoother/real-single-imu.yaml
# Tuned on the 30 pyshoe VICON TRAINING walks only (pyshoe's 2-D ARMSE, one setting at a time);
# the search, its numbers and what it showed: docs/tuning.md, "real-single-imu.yaml".
gravity: 9.81          # m/s², |g_L|; a walk's meta.json "gravity" wins (9.8029: identical)
weak_ratio: 0.1        # a bias whose marginal std exceeds this fraction of its prior std is weak
sensors:
  sigma_gyr: 0.0087        # rad/s per sample: pyshoe's EKF noise, 0.5 °/s (flat over 0.005-0.015)
  sigma_acc: 0.7           # m/s² per sample: 1.4x pyshoe's EKF process noise (searched 0.3-2.0)
  density_bias_gyr: 1.0e-6 # rad/s/√s: one IMU's biases held nearly constant (tuning.md)
  density_bias_acc: 1.0e-5 # m/s²/√s: as density_bias_gyr
dynamics:                  # section IV-D; strapdown-like kinematic chain (tuning.md)
  density_p: 1.0e-3        # m/s²·√s: p follows v and a (strapdown)
  density_v: 1.0e-3        # m/s²·√s: v follows a
  density_a: 1.0e+5        # m/s³·√s: a free, set by the accelerometer
  density_q: 1.0           # rad/s²·√s: q a little loose (searched 0.1-10, best at 1)
  density_omega: 1.0e-3    # rad/s²·√s: omega follows alpha
  density_alpha: 1.0e+6    # rad/s³·√s: alpha free, omega set by the gyro
stance:                    # eqs 9-11; the labels come from a detector: the foot still rolls
  sigma_velocity: 0.01     # m/s, as pyshoe's EKF (searched 0.005-0.05, best at 0.01)
  sigma_angular_rate: 0.003 # rad/s: the default, unused while angular_rate is off
  angular_rate: false      # the foot rolls in labelled stance: held at zero rate -> gyro bias
  sigma_height: 0.01       # m: the default
  height: equal            # one training walk spans 0.65 m of stance heights; off: identical
prior:                     # gauge: defaults; biases: small (tuning.md)
  sigma_position: 1.0e-4   # m: the default
  sigma_yaw: 1.0e-4        # rad: the default
  sigma_tilt: 0.1          # rad: the default
  sigma_bias_gyr: 2.0e-4   # rad/s: one IMU's biases held nearly fixed (tuning.md)
  sigma_bias_acc: 5.0e-3   # m/s²: as sigma_bias_gyr
robust:
  loss: none               # Huber/Cauchy on stance: no gain with labels (tuning.md)
  scale: 3.0               # whitened units: the default
solver:
  max_iterations: 25       # all 30 training walks converge in 4-16 iterations
  ftol: 1.0e-10            # the default
  xtol: 1.0e-10            # the default
  gtol: 1.0e-10            # the default: 1e-8 stopped a pyshoe walk early (tuning.md)
  damping: marquardt       # the default
  initial_damping: 1.0e-16 # the default
  max_damping: 1.0e+12     # the default
  min_diagonal: 1.0e-6     # the default
  chunk_nodes: 16384       # the default
