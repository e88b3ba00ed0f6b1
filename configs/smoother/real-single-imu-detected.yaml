# Smoother settings for REAL walks of ONE foot-mounted IMU whose stance comes from a DETECTOR
# (learned, SHOE, ...), not from per-trial tuned labels (pdr.smooth.config.SmootherConfig; every
# key: docs/configuration.md). Identical to real-single-imu.yaml (tests/unit/smooth/test_config.py
# checks it) except robust (a Cauchy loss on the stance pseudo-measurements),
# stance.learned_threshold and solver.max_iterations; how each was chosen, on the 30 pyshoe
# TRAINING walks with the shipped learned detector: docs/tuning.md, "real-single-imu-detected.yaml".
# Use: pdr smooth WALK --stance learned --config configs/smoother/real-single-imu-detected.yaml
gravity: 9.81          # m/s², |g_L|; a walk's meta.json "gravity" wins (as real-single-imu.yaml)
weak_ratio: 0.1        # a bias whose marginal std exceeds this fraction of its prior std is weak
sensors:                   # as real-single-imu.yaml (docs/tuning.md)
  sigma_gyr: 0.0087        # rad/s per sample: pyshoe's EKF process noise, 0.5 °/s
  sigma_acc: 0.7           # m/s² per sample: 1.4x pyshoe's EKF process noise
  density_bias_gyr: 1.0e-6 # rad/s/√s: one IMU's biases held nearly constant
  density_bias_acc: 1.0e-5 # m/s²/√s: as density_bias_gyr
dynamics:                  # section IV-D; as real-single-imu.yaml (docs/tuning.md)
  density_p: 1.0e-3        # m/s²·√s: p follows v and a (strapdown)
  density_v: 1.0e-3        # m/s²·√s: v follows a
  density_a: 1.0e+5        # m/s³·√s: a free, set by the accelerometer
  density_q: 1.0           # rad/s²·√s: q a little loose
  density_omega: 1.0e-3    # rad/s²·√s: omega follows alpha
  density_alpha: 1.0e+6    # rad/s³·√s: alpha free, omega set by the gyro
stance:                    # eqs 9-11; as real-single-imu.yaml but for the learned_* keys
  sigma_velocity: 0.01     # m/s, as pyshoe's EKF
  sigma_angular_rate: 0.003 # rad/s: the default, unused while angular_rate is off
  angular_rate: false      # the foot rolls in stance: held at zero rate -> gyro bias
  sigma_height: 0.01       # m: the default
  height: equal            # p_z constant within each stance phase
  learned_threshold: 0.75  # searched 0.4-0.9 with the Cauchy loss: lowest mean (tuning.md)
  learned_soft: false      # the shipped detector's probability as weight: far worse (tuning.md)
prior:                     # as real-single-imu.yaml
  sigma_position: 1.0e-4   # m: the default
  sigma_yaw: 1.0e-4        # rad: the default
  sigma_tilt: 0.1          # rad: the default
  sigma_bias_gyr: 2.0e-4   # rad/s: one IMU's biases held nearly fixed
  sigma_bias_acc: 5.0e-3   # m/s²: as sigma_bias_gyr
robust:                    # the difference from real-single-imu.yaml (docs/tuning.md)
  loss: cauchy             # Cauchy beat Huber and no loss with detected stance
  scale: 3.0               # whitened units (0.03 m/s of zero velocity): searched 2-10
  apply_to: stance         # the stance pseudo-measurements (eqs 9-11)
solver:
  max_iterations: 50       # robust stance: 5-44 iterations on the training walks (tuning.md)
  ftol: 1.0e-10            # the default
  xtol: 1.0e-10            # the default
  gtol: 1.0e-10            # the default: 1e-8 stopped a pyshoe walk early (tuning.md)
  damping: marquardt       # the default
  initial_damping: 1.0e-16 # the default
  max_damping: 1.0e+12     # the default
  min_diagonal: 1.0e-6     # the default
  chunk_nodes: 16384       # the default
