# Smoother settings for REAL walks of ONE foot-mounted IMU whose stance comes from a DETECTOR
# (learned, SHOE, ...), not from per-trial tuned labels. Identical to real-single-imu.yaml (see
# its header for how every value was chosen; tests/unit/smooth/test_config.py checks that the
# two agree) except in three places: a Cauchy loss on the stance pseudo-measurements (eqs 9-11,
# robust.apply_to: stance), so that a sample called stance while the foot moves loses its
# weight instead of stopping the foot, and the learned detector's threshold for the smoother
# (stance.learned_threshold 0.75; the model card's 0.65 is its best per-sample F1), and
# solver.max_iterations 50: the robust loss re-weights the stance rows at every iteration and
# needs more of them (measured with the shipped detector at 0.75: training walks 5-44
# iterations, validation 5-19, koroglu 8-28; at 25, 5 of the 30 training walks and koroglu
# exp35 stopped at max-iterations, with the same errors to 0.1 mm).
# Use: pdr smooth WALK --stance learned --config configs/smoother/real-single-imu-detected.yaml
#
# stance.learned_soft stays false: the shipped detector's probability as a soft weight is far
# worse than its mask (6 inner-validation walks, pdr.detect.scores.PYSHOE_INNER_VALIDATION,
# median 0.101 m soft against 0.054 m with the mask at 0.75: python -m pdr.bench.datasets
# pyshoe --walks inner --config THIS --detector learned [--soft]). It is for detectors trained
# on the trajectory with soft weights (training/trajectory.py, models/README.md).
#
# Chosen on the 30 pyshoe TRAINING walks with the shipped learned detector (threshold 0.65),
# pyshoe's 2-D ARMSE, median / mean (the validation walks were not used):
#   real-single-imu.yaml (no robust loss)           0.0680 / 0.1053
#   Cauchy on stance, scale 2 / 3 / 5 / 10          0.0621 / 0.0620 / 0.0669 / 0.0678 (median)
#                                                   0.0943 / 0.0940 / 0.0990 / 0.1062 (mean)
#   Huber on stance, scale 3                        0.0675 / 0.1044
# then, with Cauchy scale 3, the learned detector's threshold (stance.learned_threshold):
#   0.4 / 0.5 / 0.65 / 0.75 / 0.8 / 0.85 / 0.9
#   median 0.0640 / 0.0633 / 0.0620 / 0.0560 / 0.0550 / 0.0687 / 0.0798
#   mean   0.1013 / 0.0976 / 0.0940 / 0.0879 / 0.0935 / 0.0898 / 0.1143
#   -> 0.75: the lowest mean, a median within 1 mm of the lowest (0.8), further from the rise
#   at 0.85. With the robust loss overruling false stance, a stricter threshold gives fewer
#   false stance samples to overrule. (Soft stance, weights p or p^2: medians 0.106 / 0.069.)
# Seen after the choice: the loss is not convex, a walk whose estimate is far off can end
# further off (validation walk 2017-12-15-18-03-05: 0.55 -> 1.53 m; koroglu exp35: 1.19 ->
# 3.38 m); with the per-trial labels it discards good zero-velocity samples (training median
# 0.0458 -> 0.0556), hence not in real-single-imu.yaml. Results: models/README.md, "Downstream".
gravity: 9.81          # m/s², |g_L|; a walk's meta.json "gravity" wins
weak_ratio: 0.1        # a bias whose marginal std exceeds this fraction of its prior std is weak
sensors:
  sigma_gyr: 0.0087        # rad/s per sample: pyshoe's EKF process noise, 0.5 °/s
  sigma_acc: 0.7           # m/s² per sample: 1.4x pyshoe's EKF process noise (header)
  density_bias_gyr: 1.0e-6 # rad/s/√s: biases held nearly constant (see the header)
  density_bias_acc: 1.0e-5 # m/s²/√s
dynamics:                  # section IV-D
  density_p: 1.0e-3        # m/s²·√s: p follows v and a (strapdown)
  density_v: 1.0e-3        # m/s²·√s: v follows a
  density_a: 1.0e+5        # m/s³·√s: a free, set by the accelerometer
  density_q: 1.0           # rad/s²·√s: q follows omega and alpha, a little loose (header)
  density_omega: 1.0e-3    # rad/s²·√s: omega follows alpha
  density_alpha: 1.0e+6    # rad/s³·√s: alpha free, omega set by the gyro
stance:                    # eqs 9-11; the labels come from a detector: the foot still rolls
  sigma_velocity: 0.01     # m/s, as pyshoe's EKF (0.005 and 0.02 were worse, header)
  # Zero angular rate off: the foot rolls during labelled stance (mean |omega| over pyshoe
  # stance samples 0.046 rad/s); held at zero rate, a roll-over turns into gyro bias.
  sigma_angular_rate: 0.003 # rad/s (unused while angular_rate is off)
  angular_rate: false
  sigma_height: 0.01       # m
  # equal: p_z constant within each stance phase (one training walk, 2018-02-09-11-16-53,
  # spans 0.65 m of stance heights); off gave the same 2-D ARMSE on all 30 training walks.
  height: equal
  learned_threshold: 0.75  # a learned detector's stance mask from p >= 0.75 (header)
  learned_soft: false      # true: a learned detector's probability as the stance weight
prior:                     # gauge: defaults; biases: small, see the header
  sigma_position: 1.0e-4   # m
  sigma_yaw: 1.0e-4        # rad
  sigma_tilt: 0.1          # rad
  sigma_bias_gyr: 2.0e-4   # rad/s
  sigma_bias_acc: 5.0e-3   # m/s²
robust:                    # the one difference from real-single-imu.yaml (header)
  loss: cauchy
  scale: 3.0               # whitened units: 0.03 m/s of zero-velocity residual
  apply_to: stance
solver:
  max_iterations: 50       # robust stance: 5-44 iterations on the training walks (header)
  ftol: 1.0e-10            # |F - F'| (a trial step) or the predicted decrease <= ftol·F
  xtol: 1.0e-10            # ‖δ‖ <= xtol·(‖x‖ + xtol)
  gtol: 1.0e-10            # max_j |g_j| / sqrt(H_jj·2F) (cosine of r, J's columns); 1e-8 stopped a pyshoe walk 1.3 mm early
  damping: marquardt
  initial_damping: 1.0e-16
  max_damping: 1.0e+12
  min_diagonal: 1.0e-6
  chunk_nodes: 200000
