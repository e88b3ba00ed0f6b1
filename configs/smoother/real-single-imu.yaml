# Smoother settings for REAL walks of ONE foot-mounted IMU with noisy stance labels
# (pdr.smooth.config.SmootherConfig; every key is documented there, unknown keys are an error).
# Use: pdr smooth ... --config configs/smoother/real-single-imu.yaml, or
#      python -m pdr.bench.datasets pyshoe --config configs/smoother/real-single-imu.yaml
#
# Tuned on: pyshoe VICON TRAINING walks only (pdr.detect.scores.PYSHOE_TRAIN; LORD MicroStrain
# 3DM-GX3-25 on a shoe, 200 Hz, stance = pyshoe's per-trial tuned detector output), metric
# pyshoe's 2-D ARMSE, a hand search of ~20 settings on 1-3 short training walks
# (2017-11-27-11-13-41, 2018-02-22-10-10-56, 2017-12-15-17-59-50, then 2017-11-22-11-25-20 and
# 2017-11-22-11-35-59, the two where the smoother trailed the EKF most), 10 LM iterations each,
# starting from the loose sensor/stance values below. PYSHOE_VALIDATION was not used.
# What mattered: the bias priors and walks (see sensors), ZARU off, and the dynamics densities
# (the kinematic chain of section IV-D). The defaults, made for the smooth simulated gait, are too
# tight for a real foot (heel strike: angular
# rate changes by rad/s within a sample): on 2017-11-27-11-13-41 (EKF 0.074 m) the ARMSE went
# 0.27 m (defaults) -> 0.19 (q, omega 1.0) -> 0.11 (10) -> 0.074 (q, omega 30; p, v 3;
# alpha 1e4), and back up to 0.18 m with everything 10x looser again (q, omega 100, p, v 10,
# alpha 1e5, a 1e4). Height mode and a Cauchy loss changed little (Cauchy was worse: 0.086 vs
# 0.074 m), see the comments per key. Results (all 38 walks, validation apart): the report of the
# helper that tuned it, `python -m pdr.bench.datasets pyshoe --config <this file>`.
gravity: 9.81          # m/s², |g_L|; a walk's meta.json "gravity" wins
weak_ratio: 0.1        # a bias whose marginal std exceeds this fraction of its prior std is weak
sensors:
  # 4x the MPU-9250-at-rest defaults: a LORD MicroStrain on a moving foot (vibration, impacts,
  # scale/misalignment errors that grow with the huge foot rates). pyshoe's own EKF uses
  # 0.5 m/s² and 0.5 °/s per sample as process noise; 3x larger still (0.03 rad/s, 0.3 m/s²)
  # gave the same ARMSE on the 3 walks (0.0814 vs 0.0815 m mean).
  sigma_gyr: 0.01          # rad/s per sample
  sigma_acc: 0.1           # m/s² per sample
  # Bias walks and first-bias priors as small as pdr's EKF (pdr.ekf.EkfConfig): wide ones let
  # the weakly observable biases of ONE IMU absorb model errors. This was the largest single
  # gain: on 2017-11-22-11-25-20 / 2017-11-22-11-35-59 (EKF 0.033 / 0.039 m) the ARMSE went
  # 0.082 / 0.119 m (defaults 3e-4, 3e-3, 1 °/s, 0.5 m/s²) -> 0.037 / 0.033 m.
  density_bias_gyr: 1.0e-5 # rad/s/√s
  density_bias_acc: 1.0e-4 # m/s²/√s
dynamics:                  # section IV-D; see the header for the search
  density_p: 3.0           # m/s²·√s
  density_v: 3.0           # m/s²·√s
  density_a: 100.0         # m/s³·√s (default; 1e4 together with alpha 1e5 was worse)
  density_q: 30.0          # rad/s²·√s
  density_omega: 30.0      # rad/s²·√s
  density_alpha: 1.0e+4    # rad/s³·√s
stance:                    # eqs 9-11; the labels come from a detector: the foot still rolls
  # during labelled stance (mean |omega| over pyshoe stance samples 0.046 rad/s), so zero
  # velocity is soft: 10x the default (0.03 was slightly better than 0.01 on the 3 walks: mean
  # ARMSE 0.0800 vs 0.0815 m). Zero angular rate is in effect OFF (10 rad/s; the config has no
  # off switch): a roll-over in labelled stance turns into gyro bias, as pdr's EKF notes for
  # its ZARU (off by default). With the small bias priors: 0.3 rad/s gave 0.037 / 0.033 m,
  # 10 rad/s 0.033 / 0.025 m on 2017-11-22-11-25-20 / 2017-11-22-11-35-59.
  sigma_velocity: 0.03     # m/s
  sigma_angular_rate: 10.0 # rad/s
  sigma_height: 0.01       # m
  # equal: p_z constant within each stance phase. Mixed motions in the VICON area; the floor is
  # flat to ~1 cm in most walks but one training walk (2018-02-09-11-16-53) spans 0.65 m of
  # stance heights. zero / equal / off gave the same ARMSE (2-D metric) on 2017-11-27-11-13-41.
  height: equal
prior:                     # gauge: defaults; biases: see sensors
  sigma_position: 1.0e-4   # m
  sigma_yaw: 1.0e-4        # rad
  sigma_tilt: 0.1          # rad
  sigma_bias_gyr: 0.002    # rad/s (0.11 °/s), as pdr's EKF; see sensors
  sigma_bias_acc: 0.05     # m/s², as pdr's EKF
robust:
  loss: none               # cauchy (scale 3) was worse on 2017-11-27-11-13-41: 0.086 vs 0.074 m
  scale: 3.0               # whitened units
solver:
  # 10 iterations (all 38 pyshoe walks in ~10 min on one core); with the default (tight)
  # dynamics more iterations made the ARMSE worse (0.27 m at 10, 0.30 m at 30).
  max_iterations: 10
  ftol: 1.0e-10
  xtol: 1.0e-10
  gtol: 1.0e-8
  damping: marquardt
  initial_damping: 1.0e-16
  max_damping: 1.0e+12
  min_diagonal: 1.0e-6
  chunk_nodes: 200000
