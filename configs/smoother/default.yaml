# Smoother settings for a calibrated MEMS array with clean stance (pdr.smooth.config.SmootherConfig,
# whose defaults this file equals). Every key: docs/configuration.md; where the values came
# from: docs/tuning.md, "default.yaml". Unknown keys are an error.
# sigma_*: standard deviation of one sample; density_*: continuous-time density (unit·√s),
# scaled with each sample period as pdr/smooth/factors.py states.
gravity: 9.81          # m/s², |g_L|; a walk's meta.json "gravity" wins
weak_ratio: 0.1        # a bias whose marginal std exceeds this fraction of its prior std is weak
time_stamps: actual    # actual | regular (a steady clock fitted to jittery stamps)
initial: strapdown     # LM start: strapdown (tilt from gravity at stance, ZUPT de-drift) | ekf
start_window_s: 600.0  # s; walks over 1.5x this start from the smoother on overlapping windows
start_overlap_s: 60.0  # s, overlap of those windows
sensors:
  sigma_gyr: 0.0025        # rad/s per sample (MPU-9250 class at 200 Hz: 0.01 °/s/√Hz · √200)
  sigma_acc: 0.042         # m/s² per sample (300 µg/√Hz · √200)
  density_bias_gyr: 3.0e-4 # rad/s/√s, gyro bias random walk (eq 5)
  density_bias_acc: 3.0e-3 # m/s²/√s, accelerometer bias random walk (eq 8)
dynamics:                  # section IV-D
  density_p: 0.01          # m/s²·√s, acceleration noise of the position equation
  density_v: 0.01          # m/s²·√s, acceleration noise of the velocity equation
  density_a: 100.0         # m/s³·√s, jerk (acceleration random walk)
  density_q: 0.01          # rad/s²·√s, angular-acceleration noise of the orientation equation
  density_omega: 0.01      # rad/s²·√s, angular-acceleration noise of the angular-rate equation
  density_alpha: 1000.0    # rad/s³·√s, angular jerk (angular-acceleration random walk)
stance:                    # pseudo-measurements at stance samples, eqs 9-11
  sigma_velocity: 0.003    # m/s
  sigma_angular_rate: 0.003 # rad/s
  angular_rate: true       # apply zero angular rate (eq 10) at all
  sigma_height: 0.01       # m
  height: zero             # zero (flat floor) | equal (constant within each stance) | off
  learned_threshold: null  # a learned detector's threshold for the smoother (null: the card's)
  learned_soft: false      # a learned detector's probability as the stance weight (as --soft)
prior:                     # first state (gauge) and weak priors on the first biases (around 0)
  sigma_position: 1.0e-4   # m
  sigma_yaw: 1.0e-4        # rad
  sigma_tilt: 0.1          # rad, around the initial guess's roll/pitch (from gravity)
  sigma_bias_gyr: 0.01745  # rad/s (1 °/s)
  sigma_bias_acc: 0.5      # m/s²
robust:
  loss: none               # none | huber | cauchy
  scale: 3.0               # whitened units
  apply_to: sensors        # sensors (gyro, accelerometer blocks) | stance (eqs 9-11) | all
solver:                    # Levenberg-Marquardt, rules in pdr/smooth/solver.py
  max_iterations: 30
  ftol: 1.0e-10            # |F - F'| (a trial step) or the predicted decrease <= ftol·F
  xtol: 1.0e-10            # ‖δ‖ <= xtol·(‖x‖ + xtol)
  gtol: 1.0e-10            # max_j |g_j|/sqrt(H_jj·2F); 1e-8 stopped early (docs/tuning.md)
  damping: marquardt       # marquardt (D = diag H) | identity
  initial_damping: 1.0e-16
  max_damping: 1.0e+12
  min_diagonal: 1.0e-6
  chunk_nodes: 16384       # rows (nodes x sensors) linearized at a time (memory bound)
  linear_solver: auto      # auto (seq on CPU: in place, less memory; cr on GPU) | cr | seq
  num_threads: 1           # torch CPU threads (0: torch's); small blocks: see docs/performance.md
online:                    # the fixed-lag smoother (pdr stream; docs/online.md), not the batch one
  lag: 2.0                 # a sample's estimate is final this far behind the newest sample
  lag_unit: strides        # strides (stance phases begun since) | seconds
  max_lag_s: 10.0          # s, the window never keeps more (long standstills)
  max_interval_s: 1.5      # s; an update at every stance onset, or after this much data
  max_iterations: 1        # LM iterations per update (the last one: solver.max_iterations)
