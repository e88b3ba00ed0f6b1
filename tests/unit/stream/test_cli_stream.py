"""``pdr stream`` end to end: every input mode, the faults, the outputs, the signals."""

import io
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pdr.cli.main import main
from pdr.data.atomic import check_unit
from pdr.data.io import write_walk
from pdr.data.results import read_trajectory
from pdr.ekf.filter import EkfStream
from pdr.stream.driver import StreamDriver
from pdr.stream.estimator import OnlineUpdate
from pdr.stream.sources import WalkSource
from pdr.stream.stance import LabelStance
from pdr.stream.writer import StreamOutputs

REPO = Path(__file__).resolve().parents[3]
EKF = ["--method", "ekf", "--stance", "labels"]


def stream(*argv) -> int:
    return main(["stream", *map(str, argv)])


def report(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def smoothed(sim_walk, tmp_path_factory):
    """``pdr smooth --method ekf`` of the walk, by stance source: its trajectory.csv bytes."""
    _, path = sim_walk
    done = {}

    def get(stance: str) -> bytes:
        if stance not in done:
            out = tmp_path_factory.mktemp("smooth") / stance.replace(" ", "")
            argv = ["smooth", str(path), "--method", "ekf", "--stance", *stance.split(),
                    "--out", str(out)]  # fmt: skip
            assert main(argv) == 0
            done[stance] = (out / "trajectory.csv").read_bytes()
        return done[stance]

    return get


def assert_outputs_complete(out: Path):
    assert not list(out.glob("*.partial")) and not list(out.glob(".*.tmp"))
    assert check_unit(out, ("trajectory.csv", "head.csv", "report.json")) is None


@pytest.mark.parametrize("stance", ["labels", "learned", "learned --soft", "shoe"])
def test_ekf_stream_of_a_walk_writes_what_pdr_smooth_ekf_writes(sim_walk, smoothed, tmp_path,
                                                                stance):  # fmt: skip
    walk, path = sim_walk
    out = tmp_path / "out"
    chosen = ["--stance", "labels"] if stance == "labels" else ["--detector", *stance.split()]
    # --chunk 1: each sample pushed alone, so the data-time latencies below are exact
    assert stream(path, "--method", "ekf", *chosen, "--chunk", 1, "--out", out) == 0
    assert (out / "trajectory.csv").read_bytes() == smoothed(stance)
    assert (out / "head.csv").read_bytes() == smoothed(stance)  # a filter: head == final
    assert_outputs_complete(out)
    r = report(out)
    assert r["status"] == "filtered" and r["ended"] == "end of input" and r["error"] is None
    n = walk.n_samples
    assert r["samples"] == {"received": n, "estimated": n, "final": n, "bad_lines": 0,
                            "glitches_set_to_nan": 0}  # fmt: skip
    assert r["latency"]["head"]["samples"] == n and r["lookahead_s"]["unit_check"] == 0.0
    if stance == "labels":
        # the EKF holds its first stance phase back until it ends (the initial tilt), then
        # every sample's estimate is out with the sample
        first_swing = int(np.flatnonzero(~walk.stance)[0])
        assert r["latency"]["head"]["data_max_s"] == pytest.approx(walk.t[first_swing])
        assert r["latency"]["head"]["data_median_s"] == 0.0
    else:
        assert r["lookahead_s"]["stance"] > 0 and r["latency"]["head"]["data_median_s"] > 0


def test_csv_file_and_stdin_inputs_give_the_walks_estimate(
    sim_walk, sim_lines, smoothed, tmp_path, monkeypatch
):
    _, path = sim_walk
    array = path / "array.json"
    assert stream(path / "imu.csv", "--array", array, *EKF, "--out", tmp_path / "file") == 0
    assert (tmp_path / "file" / "trajectory.csv").read_bytes() == smoothed("labels")
    r = report(tmp_path / "file")
    assert r["mode"] == "file" and r["lookahead_s"]["unit_check"] >= 1.0  # the unit check
    data = io.BytesIO("".join(sim_lines).encode())
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(data))
    assert stream("-", "--array", array, *EKF, "--chunk", 16, "--out", tmp_path / "stdin") == 0
    assert (tmp_path / "stdin" / "trajectory.csv").read_bytes() == smoothed("labels")
    assert report(tmp_path / "stdin")["input"] == "stdin"


def test_a_followed_file_is_estimated_as_it_is_written(sim_walk, sim_lines, smoothed, tmp_path):
    _, path = sim_walk
    f = tmp_path / "rec.csv"
    f.write_text("".join(sim_lines[:50]))
    data = "".join(sim_lines[50:]).encode()

    def writer():  # the rest in pieces that split lines, as a logger writes
        with open(f, "ab") as out:
            for i in range(0, len(data), 3000):
                out.write(data[i : i + 3000])
                out.flush()
                time.sleep(0.002)

    thread = threading.Thread(target=writer)
    thread.start()
    out = tmp_path / "out"
    status = stream(f, "--follow", "--idle-timeout", 3, "--array", path / "array.json", *EKF,
                    "--out", out)  # fmt: skip
    thread.join()
    assert status == 0
    assert (out / "trajectory.csv").read_bytes() == smoothed("labels")
    r = report(out)
    assert r["ended"] == "idle timeout (3 s without data)" and r["mode"] == "file-follow"


def test_bad_lines_are_skipped_counted_and_reported(
    sim_walk, sim_lines, smoothed, tmp_path, capsys
):
    _, path = sim_walk
    lines = list(sim_lines)
    lines.insert(400, "0.1,2,3\n")
    lines.insert(200, lines[200].replace(",", ",oops", 1))
    lines.insert(100, "\x00\x01 not a sample\n")
    f = tmp_path / "rec.csv"
    f.write_text("".join(lines))
    out = tmp_path / "out"
    assert stream(f, "--array", path / "array.json", *EKF, "--out", out) == 0
    err = capsys.readouterr().err
    assert "pdr: warning: " in err and "rec.csv, row 100: 1 field(s), the header has 60" in err
    assert (out / "trajectory.csv").read_bytes() == smoothed("labels")
    r = report(out)
    assert r["samples"]["bad_lines"] == 3 and len(r["bad_lines"]) == 3
    assert "column 'gyr0_x': not a number" in r["bad_lines"][1]


@pytest.mark.parametrize("bad_row", [100, 500])  # in the unit check's first second, later
def test_time_going_back_stops_the_stream_with_the_valid_part_written(
    sim_walk, sim_lines, smoothed, tmp_path, capsys, bad_row
):
    _, path = sim_walk
    lines = list(sim_lines)
    lines.insert(bad_row, lines[10])
    f = tmp_path / "rec.csv"
    f.write_text("".join(lines))
    out = tmp_path / "out"
    assert stream(f, "--array", path / "array.json", *EKF, "--out", out) == 2
    assert f"rec.csv, column 't', row {bad_row}: t must be strictly increasing" in (
        capsys.readouterr().err)  # fmt: skip
    assert_outputs_complete(out)
    r = report(out)
    assert r["status"] == "bad_input" and r["ended"] == "bad input"
    assert f"row {bad_row}" in r["error"] and r["samples"]["received"] == bad_row - 1
    # the rows before the bad one: those of a stream that ended there
    (tmp_path / "cut.csv").write_text("".join(lines[:bad_row]))
    cut = tmp_path / "cut"
    assert stream(tmp_path / "cut.csv", "--array", path / "array.json", *EKF, "--out", cut) == 0
    got = (out / "trajectory.csv").read_text()
    assert got == (cut / "trajectory.csv").read_text()
    if bad_row == 500:  # the EKF started in the first stride: the rows of the whole walk's
        assert got.splitlines() == smoothed("labels").decode().splitlines()[:bad_row]


@pytest.mark.parametrize("fault, why", [("acc_g", "looks like g"),
                                        ("t_ms", "looks like milliseconds")])  # fmt: skip
def test_wrong_units_stop_the_stream_before_any_estimate(sim_walk, sim_lines, tmp_path, fault,
                                                         why):  # fmt: skip
    walk, path = sim_walk
    f = tmp_path / "rec.csv"
    if fault == "acc_g":
        bad = walk.select(slice(None))
        bad.acc = bad.acc / 9.81
        write_walk(bad, tmp_path / "bad")
        f = tmp_path / "bad" / "imu.csv"
    else:  # t in ms (the walk writer refuses it: written line by line)
        f.write_text(
            sim_lines[0]
            + "".join(
                f"{float(line.split(',', 1)[0]) * 1000!r},{line.split(',', 1)[1]}"
                for line in sim_lines[1:]
            )
        )
    out = tmp_path / "out"
    assert stream(f, "--array", path / "array.json", *EKF, "--out", out) == 2
    r = report(out)
    assert why in r["error"] and r["samples"]["estimated"] == 0
    assert not (out / "trajectory.csv").exists() and not list(out.glob("*.partial"))


def test_outputs_of_an_earlier_run_and_the_inputs_are_never_written_over(sim_walk, tmp_path,
                                                                         capsys):  # fmt: skip
    _, path = sim_walk
    out = tmp_path / "out"
    assert stream(path, *EKF, "--out", out) == 0
    before = (out / "trajectory.csv").read_bytes()
    assert stream(path, *EKF, "--out", out) == 2
    assert "holds the outputs of an earlier run" in capsys.readouterr().err
    (out / "head.csv.partial").write_text("t\n")  # a killed stream's
    # --force removes them only once the stream can start
    assert stream(path, "--method", "ekf", "--detector", "no.onnx", "--force", "--out", out) == 2
    assert (out / "trajectory.csv").read_bytes() == before
    assert stream(path, *EKF, "--force", "--out", out) == 0
    assert (out / "trajectory.csv").read_bytes() == before
    assert not (out / "head.csv.partial").exists()
    rec = tmp_path / "o2" / "trajectory.csv"
    rec.parent.mkdir()
    rec.write_bytes((path / "imu.csv").read_bytes())
    argv = [rec, "--array", path / "array.json", *EKF, "--force", "--out", rec.parent]
    assert stream(*argv) == 2
    assert "is an input of this command" in capsys.readouterr().err
    assert rec.read_bytes() == (path / "imu.csv").read_bytes()


@pytest.mark.parametrize(
    "argv, why",
    [
        (["WALK", "--follow"], "--follow reads a CSV file"),
        (["WALK", "--array", "single"], "--array is"),
        (["CSV"], "give the sensors' geometry with --array"),
        (["-", "--array", "single", "--realtime"], "--realtime plays a walk directory"),
        (["WALK", "--detector", "shoe", "--soft"], "--soft needs stance probabilities"),
        (["WALK", "--detector", "nope"], "unknown detector 'nope'"),
        (["nowhere"], "no such walk directory or file"),
        (["WALK", "--threshold", "2"], "threshold must be in (0, 1)"),
        (["WALK", "--detector", "shoe", "--threshold", "-1"], "threshold must be a positive"),
    ],
)
def test_inconsistent_options_are_refused_before_any_work(sim_walk, tmp_path, capsys, argv, why):
    _, path = sim_walk
    argv = [str(path) if a == "WALK" else str(path / "imu.csv") if a == "CSV" else a for a in argv]
    assert stream(*argv, "--method", "ekf", "--out", tmp_path / "out") == 2
    assert why in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_refused_option_with_force_keeps_the_earlier_outputs(sim_walk, tmp_path):
    _, path = sim_walk
    out = tmp_path / "out"
    assert stream(path, *EKF, "--out", out) == 0
    before = (out / "trajectory.csv").read_bytes()
    assert stream(path, "--method", "ekf", "--threshold", "2", "--force", "--out", out) == 2
    assert (out / "trajectory.csv").read_bytes() == before


def test_print_shows_every_nth_head_estimate(sim_walk, tmp_path, capsys):
    walk, path = sim_walk
    assert stream(path, *EKF, "--print", 100, "--out", tmp_path / "out") == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == -(-walk.n_samples // 100)
    t, x, y, z = map(float, lines[1].split())
    traj = read_trajectory(tmp_path / "out" / "trajectory.csv")
    assert t == pytest.approx(traj.t[100], abs=1e-3)
    np.testing.assert_allclose([x, y, z], traj.p_l[100], atol=1e-4)


def test_real_time_playback_gives_the_same_estimate(sim_walk, tmp_path):
    walk, _ = sim_walk
    short = walk.select(slice(0, 400))  # 2 s: the first stance phase and a swing
    write_walk(short, tmp_path / "w")
    assert stream(tmp_path / "w", *EKF, "--out", tmp_path / "fast") == 0
    assert stream(tmp_path / "w", *EKF, "--realtime", "--chunk", 4, "--out", tmp_path / "rt") == 0
    fast, rt = (tmp_path / d / "trajectory.csv" for d in ("fast", "rt"))
    assert fast.read_bytes() == rt.read_bytes()
    assert report(tmp_path / "rt")["mode"] == "walk-realtime"


class LaggingFilter:
    """An estimator whose estimates are final ``lag`` samples after they first come out."""

    def __init__(self, array, lag):
        self.inner, self.lag, self.pending = EkfStream(array, 9.81), lag, []

    def _split(self, upd, final):
        if upd.head is not None:
            self.pending.append(upd.head)
        rows = _cat(self.pending)
        if rows is None:
            return OnlineUpdate(head=upd.head)
        keep = 0 if final else self.lag
        cut = max(len(rows.t) - keep, 0)
        done, rest = _take(rows, slice(0, cut)), _take(rows, slice(cut, None))
        self.pending = [rest] if len(rest.t) else []
        return OnlineUpdate(head=upd.head, final=done if cut else None)

    def push(self, t, gyr, acc, stance):
        return self._split(self.inner.push(t, gyr, acc, stance), final=False)

    def finish(self):
        return self._split(self.inner.finish(), final=True)

    def summary(self):
        return self.inner.summary()


def _cat(parts):
    if not parts:
        return None
    from pdr.data.trajectory import Trajectory

    return Trajectory(**{n: np.concatenate([getattr(p, n) for p in parts])
                         for n in ("t", "p_l", "q_lb", "v_l", "b_g", "b_a", "stance")},
                      std={k: np.concatenate([p.std[k] for p in parts])
                           for k in parts[0].std})  # fmt: skip


def _take(rows, index):
    from pdr.data.trajectory import Trajectory

    return Trajectory(**{n: getattr(rows, n)[index]
                         for n in ("t", "p_l", "q_lb", "v_l", "b_g", "b_a", "stance")},
                      std={k: v[index] for k, v in rows.std.items()})  # fmt: skip


def test_the_driver_writes_late_final_rows_and_measures_their_latency(sim_walk, smoothed,
                                                                      tmp_path):  # fmt: skip
    walk, path = sim_walk
    lag = 50
    source = WalkSource(path)
    driver = StreamDriver(source, lambda rate: LabelStance("w"), LaggingFilter(walk.array, lag),
                          StreamOutputs(tmp_path), chunk=7)  # fmt: skip
    r = driver.run()
    assert driver.exit_status == 0
    assert (tmp_path / "head.csv").read_bytes() == smoothed("labels")
    assert (tmp_path / "trajectory.csv").read_bytes() == smoothed("labels")
    dt = float(np.median(np.diff(walk.t)))
    head, final = r["latency"]["head"], r["latency"]["final"]
    # data time: a final row comes out `lag` samples (up to a chunk more) after its head row
    assert final["data_median_s"] - head["data_median_s"] == pytest.approx(lag * dt, abs=7 * dt)
    assert final["samples"] == head["samples"] == walk.n_samples


def _wait_for_rows(path: Path, rows: int, proc) -> None:
    deadline = time.monotonic() + 120  # only a guard against a hang
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and path.read_text().count("\n") > rows:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path} never got {rows} rows: {proc.poll()=}")


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_ends_the_stream_with_every_estimate_written(sim_walk, sim_lines, smoothed,
                                                              tmp_path, sig):  # fmt: skip
    import signal

    _, path = sim_walk
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "pdr", "stream", "-", "--array", str(path / "array.json"), *EKF,
           "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    sent = 600  # stdin stays open: only the signal can end the stream
    proc.stdin.write("".join(sim_lines[: sent + 1]).encode())
    proc.stdin.flush()
    _wait_for_rows(out / "head.csv.partial", 400, proc)
    proc.send_signal(getattr(signal, sig))
    proc.wait(timeout=120)  # stdin still open: closing it first would race the signal (EOF)
    err = proc.stderr.read()
    proc.stdin.close()
    assert proc.returncode == 0, err.decode()
    assert_outputs_complete(out)
    r = report(out)
    assert r["ended"] == sig and r["samples"]["received"] <= sent
    got = (out / "trajectory.csv").read_text().splitlines()
    full = smoothed("labels").decode().splitlines()
    assert 400 < len(got) - 1 <= sent and got == full[: len(got)]  # every row as the batch's


def test_without_torch_the_smoother_is_refused_with_the_extra_and_the_ekf_streams(
    sim_walk, tmp_path
):
    _, path = sim_walk
    script = f"""
import sys
sys.modules["torch"] = None  # torch is not installed
from pdr.cli.main import main
print(main(["stream", {str(path)!r}, "--stance", "labels", "--out", {str(tmp_path / "s")!r}]))
print(main(["stream", {str(path)!r}, "--method", "ekf", "--stance", "labels", "--out",
            {str(tmp_path / "e")!r}]))
print([m for m in sys.modules if m.split(".")[0] == "torch" and sys.modules[m] is not None])
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO)
    assert out.stdout.split("\n")[:3] == ["2", "0", "[]"], out.stderr
    assert "pdr stream --method smoother needs torch, in the 'smooth' extra" in out.stderr
    assert "--method ekf" in out.stderr
    assert not (tmp_path / "s").exists() and (tmp_path / "e" / "trajectory.csv").is_file()


def test_the_fixed_lag_smoother_streams_every_sample_once(sim_walk, tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("pdr.smooth.fixed_lag")
    walk, _ = sim_walk
    short = walk.select(slice(0, 500))
    write_walk(short, tmp_path / "w")
    out = tmp_path / "out"
    assert stream(tmp_path / "w", "--stance", "labels", "--chunk", 25, "--out", out) in (0, 3)
    head = read_trajectory(out / "head.csv")
    final = read_trajectory(out / "trajectory.csv")
    np.testing.assert_array_equal(head.t, short.t)
    np.testing.assert_array_equal(final.t, short.t)
    assert np.isfinite(final.p_l).all()
    r = report(out)
    assert r["method"] == "smoother" and r["config"]["online"]["lag"] >= 0


class DivergingFilter(EkfStream):
    """The EKF fed accelerations 1e200 times too large from ``t_bad`` on: it diverges there."""

    def __init__(self, array, t_bad):
        super().__init__(array, 9.81)
        self.t_bad = t_bad

    def push(self, t, gyr, acc, stance):
        acc = np.where((np.asarray(t) >= self.t_bad)[:, None, None], acc * 1e200, acc)
        with np.errstate(over="ignore", invalid="ignore"):
            return super().push(t, gyr, acc, stance)


def test_an_estimator_that_fails_ends_the_stream_with_exit_3_and_says_so(sim_walk, tmp_path):
    walk, path = sim_walk
    t_bad = float(walk.t[walk.n_samples // 2])
    driver = StreamDriver(WalkSource(path), lambda rate: LabelStance("w"),
                          DivergingFilter(walk.array, t_bad), StreamOutputs(tmp_path),
                          chunk=16)  # fmt: skip
    r = driver.run()
    assert driver.exit_status == 3  # not converged: never a silent 0
    assert r["status"] == "failed" and r["estimator"]["details"]["failed_at_t"] >= t_bad
    rows = read_trajectory(tmp_path / "trajectory.csv")  # every row came out, the file is whole
    assert len(rows.t) == walk.n_samples
    before = rows.t < t_bad
    assert np.isfinite(rows.p_l[before]).all() and not np.isfinite(rows.p_l[~before]).all()
