"""``pdr stream``: estimate a walk online, sample by sample, as its readings come in.

Input: a walk directory (played back as fast as possible, or ``--realtime``), a CSV file of
``imu.csv`` columns (``--follow`` while it is still being written), or ``-`` (stdin); stance:
the learned detector streamed (default), a classical detector with its half-window look-ahead,
or the input's labels; estimator: the fixed-lag smoother (:mod:`pdr.smooth.fixed_lag`, needs
torch) or the EKF (:class:`pdr.ekf.filter.EkfStream`, numpy only). ``--out DIR`` gets
``head.csv`` (each sample's first estimate), ``trajectory.csv`` (the final ones) and
``report.json`` (:mod:`pdr.stream.writer`, :mod:`pdr.stream.driver`). SIGINT and SIGTERM end
the stream as the end of the input does. The module imports nothing heavy; torch only with
``--method smoother``.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from pdr.detect.classical import CLASSICAL_DETECTORS
from pdr.detect.registry import is_learned, onnx_path
from pdr.errors import PdrError

if TYPE_CHECKING:
    from pdr.smooth.config import SmootherConfig

HELP = ("estimate a walk online as its readings come (walk played back, growing CSV, stdin): "
        "head.csv, trajectory.csv, report.json")  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``pdr stream``."""
    parser.add_argument(
        "input",
        help="walk directory, CSV file with imu.csv's columns, or - (stdin, the header first)",
    )
    parser.add_argument("--out", required=True, help="output directory")
    src = parser.add_argument_group("input")
    src.add_argument(
        "--follow", action="store_true",
        help="the CSV file is still being written: read its new lines as they come; it has "
        "ended after --idle-timeout s without one",
    )  # fmt: skip
    src.add_argument(
        "--idle-timeout", type=float, default=5.0, metavar="S",
        help="s without new data that end a followed file (default 5)",
    )  # fmt: skip
    src.add_argument(
        "--realtime", action="store_true",
        help="play a walk directory back at the speed of its time stamps (default: as fast as "
        "possible)",
    )  # fmt: skip
    src.add_argument(
        "--array", metavar="NAME|FILE",
        help="the sensors' geometry of a CSV file or stdin: mimu22bt, mimu4444, single or an "
        "array.json (a walk directory has its own)",
    )  # fmt: skip
    src.add_argument(
        "--chunk", type=int, default=50, metavar="N",
        help="most samples taken in at a time: those that have come, up to N (default 50; "
        "a push costs about the same for 1 sample or 50)",
    )  # fmt: skip
    st = parser.add_argument_group("stance").add_mutually_exclusive_group()
    st.add_argument(
        "--detector", metavar="NAME|PATH.onnx", default="learned",
        help=f"learned (default) | {'|'.join(CLASSICAL_DETECTORS)} | PATH.onnx",
    )  # fmt: skip
    st.add_argument("--stance", choices=("labels",), help="labels: the input's stance column")
    parser.add_argument(
        "--threshold", type=float, metavar="G",
        help="the detector's threshold (default: the model card's, or the smoother config's "
        "stance.learned_threshold; for a classical detector its default)",
    )  # fmt: skip
    parser.add_argument(
        "--soft", action="store_true",
        help="weight the stance pseudo-measurements by the learned detector's probability "
        "(the config key stance.learned_soft does it too)",
    )  # fmt: skip
    est = parser.add_argument_group("estimator")
    est.add_argument(
        "--method", choices=("smoother", "ekf"), default="smoother",
        help="smoother: the fixed-lag smoother (default; needs torch) | ekf",
    )  # fmt: skip
    est.add_argument(
        "--config",
        help="smoother YAML (default: configs/smoother/default.yaml); the EKF takes its "
        "gravity and stance settings",
    )  # fmt: skip
    out = parser.add_argument_group("output")
    out.add_argument(
        "--print", dest="print_every", type=int, nargs="?", const=1, metavar="N",
        help="print every N-th head estimate on stdout as 't x y z' (N default 1)",
    )  # fmt: skip
    out.add_argument(
        "--force", action="store_true",
        help="remove the outputs of an earlier stream in --out first",
    )  # fmt: skip


def _config(args: argparse.Namespace) -> SmootherConfig | None:
    """The smoother config (``--config``, else the shipped default), loaded before any work.

    None for the EKF without ``--config`` (importing :mod:`pdr.smooth` imports torch, which the
    EKF does not need), where the config's defaults set nothing: the threshold is the card's, the
    stance a mask, gravity the EKF's default (m/s²).
    """
    from pdr.extras import install_hint, missing_extra

    if args.method == "ekf" and not args.config:
        return None
    try:
        from pdr.smooth.config import SmootherConfig
    except ModuleNotFoundError as e:
        top = missing_extra(e)
        if top is None:
            raise
        if args.method == "smoother":
            raise PdrError(f"pdr stream --method smoother needs {install_hint(top)}; or stream "
                           "with the EKF (the core install): --method ekf") from None  # fmt: skip
        raise PdrError(f"--config (a smoother config) needs {install_hint(top)}; without it "
                       "the EKF runs with the config's defaults") from None  # fmt: skip
    from pdr.config import load_config
    from pdr.resources import config_path

    return load_config(SmootherConfig, args.config or config_path("smoother", "default.yaml"))


def _check_args(args: argparse.Namespace) -> str:
    """The input's kind (``walk``, ``file``, ``stdin``), after the options' consistency."""
    if args.chunk < 1:
        raise PdrError(f"--chunk must be >= 1, got {args.chunk}")
    if not args.idle_timeout > 0:
        raise PdrError(f"--idle-timeout must be > 0 s, got {args.idle_timeout}")
    if args.print_every is not None and args.print_every < 1:
        raise PdrError(f"--print N needs N >= 1, got {args.print_every}")
    if args.input == "-":
        kind = "stdin"
    elif Path(args.input).is_dir():
        kind = "walk"
    elif Path(args.input).is_file():
        kind = "file"
    else:
        raise PdrError(f"{args.input}: no such walk directory or file (use - for stdin)")
    if args.follow and kind != "file":
        raise PdrError("--follow reads a CSV file as it grows; give the file, not "
                       f"{'stdin' if kind == 'stdin' else 'a walk directory'}")  # fmt: skip
    if args.realtime and kind != "walk":
        raise PdrError("--realtime plays a walk directory back; a file or stdin comes at its "
                       "own pace")  # fmt: skip
    if kind == "walk" and args.array:
        raise PdrError(f"{args.input} is a walk directory with its own array.json: --array is "
                       "for a CSV file or stdin")  # fmt: skip
    if kind != "walk" and not args.array:
        raise PdrError(f"{'stdin' if kind == 'stdin' else args.input}: give the sensors' "
                       "geometry with --array NAME|FILE (mimu22bt, mimu4444, single, or an "
                       "array.json)")  # fmt: skip
    if args.soft and (args.stance == "labels" or args.detector in CLASSICAL_DETECTORS):
        raise PdrError("--soft needs stance probabilities: a learned detector (labels and "
                       "classical detectors give a 0/1 mask)")  # fmt: skip
    return kind


def _check_outputs(args: argparse.Namespace, inputs: list[Path]) -> list[Path]:
    """Check the output folder before any work; returns an earlier stream's files there."""
    from pdr.data.atomic import check_output_dir, refuse_overwriting
    from pdr.stream.writer import OUTPUTS, partial_path

    out = Path(args.out)
    check_output_dir(out)
    files = [out / name for name in OUTPUTS]
    files += [partial_path(f) for f in files[:2]]
    refuse_overwriting(files, inputs)
    there = [f for f in files if f.exists()]
    if there and not args.force:
        names = ", ".join(f.name for f in there)
        raise PdrError(f"{out} holds the outputs of an earlier run ({names}): choose another "
                       "--out, or pass --force to remove them")  # fmt: skip
    return there


def _stance_factory(args, source, cfg: SmootherConfig | None, soft: bool):
    """The stance provider, built once the input's rate is known (Hz)."""
    from pdr.stream import stance

    gravity = source.gravity
    if args.stance == "labels":
        return lambda rate: stance.LabelStance(source.name)
    # Checked here, before the stream starts (and --force removes earlier outputs); the
    # providers need the input's rate, known only after its first second for a file or stdin.
    if args.detector in CLASSICAL_DETECTORS:
        if args.threshold is not None:
            stance.check_classical_threshold(args.threshold)
        return lambda rate: stance.ClassicalStance(args.detector, source.array, rate, gravity,
                                                   args.threshold)  # fmt: skip
    if not is_learned(args.detector):
        raise PdrError(f"unknown detector {args.detector!r}; use learned, "
                       f"{', '.join(CLASSICAL_DETECTORS)} or a path to an .onnx model")  # fmt: skip
    onnx_path(args.detector)  # the model file is there (names it if not)
    threshold = args.threshold
    if threshold is None and cfg is not None:
        threshold = cfg.stance.learned_threshold
    if threshold is not None:
        stance.check_learned_threshold(threshold)
    return lambda rate: stance.LearnedStance(args.detector, source.array, rate, gravity,
                                             threshold, soft)  # fmt: skip


def _printer(every: int):
    """``--print``: every ``every``-th head row as ``t x y z`` on stdout.

    A closed stdout (``| head``) ends the printing, not the stream.
    """
    import os
    import warnings

    count, closed = 0, False

    def show(rows) -> None:
        nonlocal count, closed
        lines = []
        for j in range(len(rows.t)):
            if count % every == 0:
                x, y, z = rows.p_l[j]
                lines.append(f"{rows.t[j]:.3f} {x:.4f} {y:.4f} {z:.4f}\n")
            count += 1
        if closed or not lines:
            return
        try:
            sys.stdout.write("".join(lines))
            sys.stdout.flush()
        except BrokenPipeError:
            closed = True
            devnull = os.open(os.devnull, os.O_WRONLY)  # so that the exit's flush stays quiet
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
            warnings.warn("stdout was closed: --print stops, the stream goes on", stacklevel=2)

    return show


def _signals(stop: threading.Event, driver) -> dict:
    """SIGINT/SIGTERM end the stream (a second one acts at once); returns the old handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    old = {}

    def handler(signum, frame):
        if driver.stop_reason is None:
            driver.stop_reason = signal.Signals(signum).name
        stop.set()
        signal.signal(signum, old.get(signum, signal.SIG_DFL))

    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, handler)
    return old


def run(args: argparse.Namespace) -> int:
    """Run ``pdr stream``."""
    from pdr.data.array import load_array
    from pdr.data.atomic import remove_leftovers
    from pdr.stream.sources import CsvFileSource, StdinSource, WalkSource

    kind = _check_args(args)
    cfg = _config(args)
    soft = args.soft or (cfg is not None and cfg.stance.learned_soft and args.stance is None
                         and args.detector not in CLASSICAL_DETECTORS)  # fmt: skip
    array = load_array(args.array) if args.array else None
    inputs = [Path(p) for p in (args.config, args.array) if p and Path(p).is_file()]
    if args.detector.endswith(".onnx"):
        inputs.append(Path(args.detector))
    if kind == "walk":
        from pdr.data.io import walk_files

        inputs += walk_files(args.input)
    elif kind == "file":
        inputs.append(Path(args.input))
    earlier = _check_outputs(args, inputs)

    stop = threading.Event()
    if kind == "walk":
        source = WalkSource(args.input, realtime=args.realtime, wait=stop.wait)
    elif kind == "file":
        source = CsvFileSource(args.input, array, follow=args.follow,
                               idle_timeout=args.idle_timeout, wait=stop.wait)  # fmt: skip
    else:
        source = StdinSource(array)
    try:
        driver = _driver(args, kind, source, cfg, soft, stop)
        for f in earlier:  # --force, once the input and the estimator are ready
            f.unlink()
        remove_leftovers(args.out)
        old = _signals(stop, driver)
        try:
            report = driver.run()
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
    finally:
        source.close()
    return _summary(report, driver.exit_status, Path(args.out))


def _driver(args, kind, source, cfg, soft, stop):
    """The stance provider, the estimator and the outputs of the stream, in a driver."""
    from pdr.config import to_dict
    from pdr.stream.driver import StreamDriver
    from pdr.stream.writer import StreamOutputs

    gravity = source.gravity if source.gravity is not None or cfg is None else cfg.gravity
    make_stance = _stance_factory(args, source, cfg, soft)
    if args.method == "smoother":
        from pdr.smooth.fixed_lag import FixedLagSmoother

        if soft:
            stance_cfg = dataclasses.replace(cfg.stance, learned_soft=True)
            cfg = dataclasses.replace(cfg, stance=stance_cfg)
        estimator = FixedLagSmoother(source.array, gravity, cfg)
        config = to_dict(cfg)
    else:
        from pdr.ekf.filter import EkfConfig, EkfStream

        ekf = EkfConfig()
        given = {} if gravity is None else {"gravity": gravity}  # else the EKF's default
        estimator = EkfStream(source.array, config=ekf, **given)
        gravity = estimator.gravity
        config = {"ekf": dataclasses.asdict(ekf), "gravity": gravity}
    mode = kind + "-follow" * args.follow + "-realtime" * args.realtime
    info = {"input": "stdin" if kind == "stdin" else str(args.input), "mode": mode,
            "method": args.method, "soft": soft, "gravity": gravity}  # fmt: skip
    on_head = _printer(args.print_every) if args.print_every else None
    return StreamDriver(source, make_stance, estimator, StreamOutputs(args.out),
                        chunk=args.chunk, stop=stop, on_head=on_head, info=info,
                        config=config)  # fmt: skip


def _summary(report: dict, status: int, out: Path) -> int:
    s = report["samples"]
    lat = report["latency"]["head"]
    delay = ""
    if lat["median_s"] is not None:
        delay = f"; latency median {lat['median_s'] * 1e3:.1f} ms, max {lat['max_s'] * 1e3:.1f} ms"
    bad = f", {s['bad_lines']} bad line(s) skipped" if s["bad_lines"] else ""
    print(f"pdr stream: {s['received']} samples ({report['duration_s']:.2f} s), {s['estimated']} "
          f"estimated{bad}; ended: {report['ended']}{delay}", file=sys.stderr)  # fmt: skip
    if report["error"]:
        print(f"pdr: error: {report['error']} (the estimates before it are written)",
              file=sys.stderr)  # fmt: skip
    elif status == 3:
        print(f"pdr: the estimator did not converge ({report['status']}); see "
              f"{out / 'report.json'}", file=sys.stderr)  # fmt: skip
    written = [n for n in ("trajectory.csv", "head.csv", "report.json") if (out / n).is_file()]
    print(f"wrote {out}: {', '.join(written)}", file=sys.stderr)
    return status
