"""Settings of the smoother, one-to-one with ``configs/smoother/default.yaml``.

Every standard deviation (``sigma_*``, per sample) and continuous-time noise density
(``density_*``) of the model lives here; :mod:`pdr.smooth.factors` documents how each enters its
residual. Load with ``pdr.config.load_config(SmootherConfig, path)``; an unknown key is an error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

HeightMode = Literal["zero", "equal", "off"]
RobustLoss = Literal["none", "huber", "cauchy"]
RobustTarget = Literal["sensors", "stance", "all"]
DampingMode = Literal["marquardt", "identity"]
LinearSolver = Literal["auto", "cr", "seq"]
TimeStamps = Literal["actual", "regular"]
InitialGuess = Literal["strapdown", "ekf"]


def _check_positive(obj: object) -> None:
    for name, value in vars(obj).items():
        if isinstance(value, float) and not value > 0.0:
            raise ValueError(f"{name} must be > 0, got {value}")


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


@dataclass(frozen=True)
class SensorNoise:
    """Measurement noise of every sensor of the array (eqs 4–8).

    Attributes:
        sigma_gyr: rad/s, std of one gyroscope sample (Σ^g = sigma_gyr² I, eq 4).
        sigma_acc: m/s², std of one accelerometer sample (Σ^a, eq 6).
        density_bias_gyr: rad/s/√s, random-walk density of a gyro bias (eq 5).
        density_bias_acc: m/s²/√s, random-walk density of an accelerometer bias (eq 8).
    """

    sigma_gyr: float = 0.0025
    sigma_acc: float = 0.042
    density_bias_gyr: float = 3e-4
    density_bias_acc: float = 3e-3

    def __post_init__(self) -> None:
        _check_positive(self)


@dataclass(frozen=True)
class DynamicsNoise:
    """Continuous-time densities of the process noises w^X of section IV-D (see factors).

    Attributes:
        density_p: m/s²·√s, acceleration noise entering the position equation.
        density_v: m/s²·√s, acceleration noise entering the velocity equation.
        density_a: m/s³·√s, jerk driving the acceleration random walk.
        density_q: rad/s²·√s, angular-acceleration noise entering the orientation equation.
        density_omega: rad/s²·√s, angular-acceleration noise entering the angular-rate equation.
        density_alpha: rad/s³·√s, angular jerk driving the angular-acceleration random walk.
    """

    density_p: float = 0.01
    density_v: float = 0.01
    density_a: float = 100.0
    density_q: float = 0.01
    density_omega: float = 0.01
    density_alpha: float = 1000.0

    def __post_init__(self) -> None:
        _check_positive(self)


@dataclass(frozen=True)
class StanceModel:
    """Pseudo-measurements at stance samples (eqs 9–11).

    Attributes:
        sigma_velocity: m/s, zero velocity (eq 9).
        sigma_angular_rate: rad/s, zero angular rate (eq 10).
        angular_rate: apply eq 10 at all; off for real stance labels in which the foot still
            rolls (a roll-over held at zero rate turns into gyro bias).
        sigma_height: m, zero height (eq 11) or equal height between consecutive stance samples.
        height: ``"zero"`` (flat floor at z = 0, eq 11), ``"equal"`` (p_z constant within each
            stance phase: stairs, ramps) or ``"off"``.
        learned_threshold: where the stance comes from a learned detector (``learned`` or an
            ``.onnx`` path), the stance probability from which a sample is stance; None: the
            model card's threshold. The smoother's best operating point can differ from the
            detector's best per-sample F1 (``real-single-imu-detected.yaml``). Applied where
            the stance mask is made (``pdr smooth``, :func:`pdr.pipeline.walk_stance`).
        learned_soft: where the stance comes from a learned detector, weight the stance
            pseudo-measurements by its probability (as ``pdr smooth --soft``) instead of using
            its mask at ``learned_threshold``: for a model trained on the trajectory with soft
            weights (``training/trajectory.py``). Labels and classical detectors stay masks.
    """

    sigma_velocity: float = 0.003
    sigma_angular_rate: float = 0.003
    angular_rate: bool = True
    sigma_height: float = 0.01
    height: HeightMode = "zero"
    learned_threshold: float | None = None
    learned_soft: bool = False

    def __post_init__(self) -> None:
        _check_positive(self)
        _check_choice("height", self.height, ("zero", "equal", "off"))
        if self.learned_threshold is not None and not 0.0 < self.learned_threshold < 1.0:
            raise ValueError(f"learned_threshold must be in (0, 1), got {self.learned_threshold}")


@dataclass(frozen=True)
class Prior:
    """Prior on the first state (fixes the gauge) and weak priors on the first biases.

    The first position is 0, the first heading 0, roll and pitch those of the initial guess
    (from gravity); the biases of the first sample are 0 ± sigma (every later bias is tied to it
    by the random walks), which keeps the normal matrix regular where the data leave a bias
    undetermined. The velocity of a walk that starts in stance is pinned by the zero-velocity
    pseudo-measurement of its first sample.

    Attributes:
        sigma_position: m, first position.
        sigma_yaw: rad, first heading (about L's z axis).
        sigma_tilt: rad, first roll and pitch (about L's x and y axes).
        sigma_bias_gyr: rad/s, first gyro biases (1 °/s).
        sigma_bias_acc: m/s², first accelerometer biases.
    """

    sigma_position: float = 1e-4
    sigma_yaw: float = 1e-4
    sigma_tilt: float = 0.1
    sigma_bias_gyr: float = 0.01745
    sigma_bias_acc: float = 0.5

    def __post_init__(self) -> None:
        _check_positive(self)


@dataclass(frozen=True)
class Robust:
    """Robust loss on residual blocks, by IRLS.

    Attributes:
        loss: ``"none"``, ``"huber"`` or ``"cauchy"``.
        scale: the loss's scale c in whitened units (a residual block's norm below c is
            treated as Gaussian).
        apply_to: which blocks: ``"sensors"`` (each sensor's gyro and accelerometer
            residuals: outlying readings), ``"stance"`` (the zero-velocity, zero-angular-rate
            and height pseudo-measurements: a sample called stance while the foot moves) or
            ``"all"``.
    """

    loss: RobustLoss = "none"
    scale: float = 3.0
    apply_to: RobustTarget = "sensors"

    def __post_init__(self) -> None:
        _check_positive(self)
        _check_choice("loss", self.loss, ("none", "huber", "cauchy"))
        _check_choice("apply_to", self.apply_to, ("sensors", "stance", "all"))


@dataclass(frozen=True)
class SolverOptions:
    """Levenberg-Marquardt options (see :func:`pdr.smooth.solver.levenberg_marquardt`).

    Attributes:
        max_iterations: most LM iterations (accepted or rejected steps).
        ftol: relative cost change (of a trial step, or predicted) that ends the run.
        xtol: step norm relative to the state norm that ends the run.
        gtol: largest cosine between the residual vector and a column of J, i.e.
            ``max_j |g_j| / sqrt(H_jj · 2F)``, that ends the run (dimensionless).
            ftol, xtol and gtol are raised to at least 10 ε of the dtype (solver module).
        damping: ``"marquardt"`` (D = diag(H), clamped) or ``"identity"`` (D = I).
        initial_damping: λ of the first iteration.
        max_damping: a walk whose λ grows past this fails.
        min_diagonal: lower clamp of diag(H) in the Marquardt damping.
        chunk_nodes: rows (nodes × sensors) linearized at a time: Jacobians and their
            assembly, a part of a walk or several short walks (bounds the transient memory).
        linear_solver: block-tridiagonal factorization of :mod:`pdr.smooth.blocktri`:
            ``"cr"`` (cyclic reduction), ``"seq"`` (block Thomas) or ``"auto"``
            (:func:`pdr.smooth.blocktri.choose_method`: ``"seq"`` on CPU, ``"cr"`` on GPUs).
            The results agree to round-off.
        num_threads: torch CPU threads while smoothing (restored afterwards); 0 leaves torch's
            setting. The blocks are small (n = 18 + 6K): on a shared 2-core machine two
            threads made a 8,557-sample walk 9 times slower (123 s against 13.6 s wall,
            load 6), one thread keeps it CPU-bound.
    """

    max_iterations: int = 30
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    damping: DampingMode = "marquardt"
    initial_damping: float = 1e-16
    max_damping: float = 1e12
    min_diagonal: float = 1e-6
    chunk_nodes: int = 16_384
    linear_solver: LinearSolver = "auto"
    num_threads: int = 1

    def __post_init__(self) -> None:
        _check_positive(self)
        _check_choice("damping", self.damping, ("marquardt", "identity"))
        _check_choice("linear_solver", self.linear_solver, ("auto", "cr", "seq"))
        for name, least in (("max_iterations", 0), ("chunk_nodes", 1), ("num_threads", 0)):
            if getattr(self, name) < least:
                raise ValueError(f"{name} must be >= {least}, got {getattr(self, name)}")


LagUnit = Literal["strides", "seconds"]


@dataclass(frozen=True)
class OnlineOptions:
    """The fixed-lag smoother (:mod:`pdr.smooth.fixed_lag`, ``pdr stream``).

    Attributes:
        lag: how far behind the newest sample a sample's estimate becomes final (it leaves
            the window, marginalized into a prior on the rest): in stance phases begun since
            (``strides``; fractions interpolate in time between their onsets) or in seconds;
            0 makes every estimate final at its first update.
        lag_unit: ``"strides"`` or ``"seconds"``.
        max_lag_s: s; the window never keeps more than this behind the newest sample (a long
            standstill has no stance onsets; this bounds the window's memory and time).
        max_interval_s: s; an update at every stance onset, or when this much data has come in
            since the last one (standing still, running).
        max_iterations: LM iterations per update (the last update, at the end of the input,
            runs up to ``solver.max_iterations``).
    """

    lag: float = 2.0
    lag_unit: LagUnit = "strides"
    max_lag_s: float = 10.0
    max_interval_s: float = 1.5
    max_iterations: int = 1

    def __post_init__(self) -> None:
        if not self.lag >= 0.0:
            raise ValueError(f"lag must be >= 0, got {self.lag}")
        for name in ("max_lag_s", "max_interval_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        _check_choice("lag_unit", self.lag_unit, ("strides", "seconds"))
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")


@dataclass(frozen=True)
class SmootherConfig:
    """All settings of the smoother.

    Attributes:
        gravity: m/s², magnitude of g_L = (0, 0, -g); a walk's meta.json ``gravity`` wins.
        weak_ratio: a bias whose marginal std (median over the walk) exceeds this fraction of
            its prior std is reported as weakly determined.
        time_stamps: the sample periods the smoother (and its EKF start) uses: ``"actual"``
            (the walk's time stamps) or ``"regular"`` (a steady clock fitted to them,
            :func:`pdr.data.resample.regular_times`: for stamps that carry the host's jitter,
            not the sensor's). Outputs keep the walk's own time stamps.
        initial: the LM's initial guess (:func:`pdr.smooth.api.initial_state`): ``"strapdown"``
            (gyro integration, tilt from gravity at every stance phase, velocity de-drifted to
            zero at every stance sample; :mod:`pdr.smooth.start`) or ``"ekf"`` (the ZUPT-aided
            EKF, a loop over samples).
        start_window_s: s; a walk longer than 1.5 × this starts from the smoother itself run on
            overlapping windows of this length (each from ``initial``), spliced in the middle
            of each overlap (:func:`pdr.smooth.api.windowed_start`): on walks of more than
            about 15 minutes the whole walk's system is too ill-conditioned in float64 for LM
            to make its way from the strapdown start (docs/performance.md, Long walks).
        start_overlap_s: s, the overlap of consecutive windows.
        online: the fixed-lag smoother's window and cadence (not used by the batch smoother).
    """

    gravity: float = 9.81
    weak_ratio: float = 0.1
    time_stamps: TimeStamps = "actual"
    initial: InitialGuess = "strapdown"
    start_window_s: float = 600.0
    start_overlap_s: float = 60.0
    sensors: SensorNoise = field(default_factory=SensorNoise)
    dynamics: DynamicsNoise = field(default_factory=DynamicsNoise)
    stance: StanceModel = field(default_factory=StanceModel)
    prior: Prior = field(default_factory=Prior)
    robust: Robust = field(default_factory=Robust)
    solver: SolverOptions = field(default_factory=SolverOptions)
    online: OnlineOptions = field(default_factory=OnlineOptions)

    def __post_init__(self) -> None:
        _check_positive(self)
        _check_choice("time_stamps", self.time_stamps, ("actual", "regular"))
        _check_choice("initial", self.initial, ("strapdown", "ekf"))
        if not self.start_overlap_s < self.start_window_s:
            raise ValueError(
                f"start_overlap_s ({self.start_overlap_s}) must be below start_window_s"
                f" ({self.start_window_s})"
            )
