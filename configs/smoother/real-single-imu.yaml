# Smoother settings for REAL walks of ONE foot-mounted IMU with noisy stance labels
# (pdr.smooth.config.SmootherConfig; every key is documented there, unknown keys are an error).
# Use: pdr smooth ... --config configs/smoother/real-single-imu.yaml, or
#      python -m pdr.bench.datasets pyshoe --config configs/smoother/real-single-imu.yaml
#
# Tuned on: pyshoe VICON TRAINING walks only (pdr.detect.scores.PYSHOE_TRAIN, 30 walks; LORD
# MicroStrain 3DM-GX3-25 on a shoe, 200 Hz, stance = pyshoe's per-trial tuned detector output),
# metric pyshoe's 2-D ARMSE, one setting changed at a time (/tmp scripts calling
# pdr.bench.datasets.run_smoother). PYSHOE_VALIDATION was not used. Median / mean over the 30
# training walks (source, pyshoe's EKF with per-trial thresholds: 0.0475 / 0.0548 m):
#
#   previous config (loose kinematics: q, omega 30; p, v 3; alpha 1e4; 10 iterations)  0.0521 / 0.0611
#   strapdown-like kinematics + EKF noise + tiny bias priors, zero velocity 0.03 m/s   0.0535 / 0.0588
#     ... + density_q 0.1 / 1 / 3 / 10                       0.0535 / 0.0509 / 0.0542 / 0.0577 (median)
#     ... density_q 1, zero velocity 0.05 / 0.03 / 0.02 / 0.01 / 0.005 m/s
#                                            0.0509 / 0.0509 / 0.0494 / 0.0481 / 0.0504 (median)
#     ... density_q 1, zero velocity 0.01, Huber loss (scale 3) at 0.03 m/s: no gain, 2x slower
#     ... height off instead of equal: identical (2-D metric)
#     ... accelerometer sigma 0.3 / 0.5 / 0.7 / 1.0 / 2.0 m/s² (zero velocity 0.01)
#                                 median 0.0516 / 0.0481 / 0.0458 / 0.0456 / 0.0484
#                                 mean   0.0547 / 0.0548 / 0.0553 / 0.0559 / 0.0576  -> 0.7
#   final settings (below)                                                        0.0458 / 0.0553
#     ... robust loss on the stance pseudo-measurements (robust.apply_to: stance):
#         Cauchy scale 3 / 5 / 10  median 0.0556 / 0.0463 / 0.0455, mean 0.0588 / 0.0572 / 0.0553;
#         Huber scale 3            median 0.0458, mean 0.0551: no gain with labels -> off
#     ... zero angular rate on at sigma 0.05 / 0.15 rad/s: median 0.0479 / 0.0460,
#         mean 0.0573 / 0.0554 -> off
#     ... time_stamps regular instead of actual (a steady clock fitted to the stamps, which
#         jitter by +-25 % of the 5 ms period; pyshoe's own EKF assumes a fixed 5 ms):
#         median 0.0463, mean 0.0552: no gain -> actual
#     ... gravity 9.8029 m/s² (pyshoe's value for these trials) instead of 9.81: identical
#     ... density_q 0.3 / 3 at these settings: median 0.0487 / 0.0548, mean 0.0559 / 0.0563
#         -> 1
#     ... gyro sigma 0.005 / 0.015 rad/s: median 0.0457 / 0.0462, mean 0.0553 / 0.0553:
#         flat -> pyshoe's 0.0087
#
# What the search showed: the kinematic chain should follow the IMU as a strapdown integration
# does (p, v, omega tight; a and alpha free, so a heel strike's jump in rate is a jump in
# alpha), with the IMU noise of pyshoe's own EKF; the orientation equation a little loose
# (density_q 1: ~0.01 rad of freedom per 1,000 samples) absorbs the gyro's errors at impacts
# without letting the heading wander (density_q 30 did: yaw was set by the ZUPTs, not the
# gyro, up to 16 deg off on the 56 s walk 2017-11-22-11-49-29); and the biases of ONE IMU,
# weakly observable, must be held almost fixed or they absorb model errors (as in pdr's EKF:
# median 0.0571 -> 0.0556 m without bias states).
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
prior:                     # gauge: defaults; biases: small, see the header
  sigma_position: 1.0e-4   # m
  sigma_yaw: 1.0e-4        # rad
  sigma_tilt: 0.1          # rad
  sigma_bias_gyr: 2.0e-4   # rad/s
  sigma_bias_acc: 5.0e-3   # m/s²
robust:
  loss: none
  scale: 3.0               # whitened units
solver:
  max_iterations: 25       # all 30 training walks converge in 4-16 iterations
  ftol: 1.0e-10            # |F - F'| (a trial step) or the predicted decrease <= ftol·F
  xtol: 1.0e-10            # ‖δ‖ <= xtol·(‖x‖ + xtol)
  gtol: 1.0e-10            # max_j |g_j| / sqrt(H_jj·2F) (cosine of r, J's columns); 1e-8 stopped a pyshoe walk 1.3 mm early
  damping: marquardt
  initial_damping: 1.0e-16
  max_damping: 1.0e+12
  min_diagonal: 1.0e-6
  chunk_nodes: 200000
