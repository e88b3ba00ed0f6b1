import io
import threading

import numpy as np
import pytest

from pdr.data.array import load_array
from pdr.data.validate import WalkFormatWarning
from pdr.errors import WalkFormatError
from pdr.stream.sources import CsvFileSource, LineParser, Samples, StdinSource, WalkSource

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.validate.WalkFormatWarning")
SINGLE = load_array("single")
HEADER = "t,gyr0_x,gyr0_y,gyr0_z,acc0_x,acc0_y,acc0_z,stance"


def read_all(source, chunk=7) -> Samples:
    parts = []
    while (s := source.read(chunk, 0.05)) is not None:
        parts.append(s)
    return Samples.concat([p for p in parts if p.n] or parts)


def assert_same_samples(s: Samples, walk):
    np.testing.assert_array_equal(s.t, walk.t)
    np.testing.assert_array_equal(s.gyr, walk.gyr)
    np.testing.assert_array_equal(s.acc, walk.acc)
    np.testing.assert_array_equal(s.stance, walk.stance.astype(float))


def test_line_parser_reads_a_line_and_says_why_a_line_is_no_sample():
    p = LineParser(HEADER, SINGLE, "rec.csv")
    t, values, stance = p.parse("0.5,1,2,3,,NaN,9.8,1", 1)
    assert t == 0.5 and stance == 1.0
    np.testing.assert_array_equal(values[:3], [1, 2, 3])
    assert np.isnan(values[3:5]).all() and values[5] == 9.8  # empty or NaN: not measured
    assert p.parse("0.6,1,2", 2) == "3 field(s), the header has 8"
    assert p.parse("0.6,1,2,x3,0,0,9.8,1", 3) == "column 'gyr0_z': not a number: 'x3'"
    assert p.parse("0.6,1,2,3,0,inf,9.8,1", 4).endswith("inf is not valid (±inf never is)")
    assert p.parse("nan,1,2,3,0,0,9.8,1", 5).startswith("column 't': t must be a finite")
    assert p.parse("0.6,1,2,3,0,0,9.8,2", 6) == "column 'stance': stance must be 0 or 1, found '2'"
    t, values, _ = p.parse("0.7,1,250,3,0,0,9.8,0", 7)  # a glitch: beyond 100 rad/s
    assert np.isnan(values[1]) and p.glitches == 1
    with pytest.raises(WalkFormatError, match=r"rec.csv, column 't', row 8: t must be strictly"):
        p.parse("0.7,1,2,3,0,0,9.8,0", 8)


def test_line_parser_refuses_a_header_of_another_format():
    with pytest.raises(WalkFormatError, match="missing required column"):
        LineParser("t,gx,gy,gz,ax,ay,az", SINGLE, "rec.csv")
    with pytest.raises(WalkFormatError, match="separated by ';'"):
        LineParser(HEADER.replace(",", ";"), SINGLE, "rec.csv")
    with pytest.raises(WalkFormatError, match=r"separated by ' ' \(space\), not commas as in imu"):
        LineParser(HEADER.replace(",", " "), SINGLE, "rec.csv")  # as read_walk names them


def test_walk_source_plays_every_sample_in_order(sim_walk):
    walk, path = sim_walk
    src = WalkSource(path)
    assert src.checked and src.rate_hz == pytest.approx(200.0)
    assert_same_samples(read_all(src, chunk=50), walk)
    assert src.ended == "end of input"


def test_walk_source_in_real_time_hands_out_samples_when_they_are_due(sim_walk):
    _, path = sim_walk
    now = [100.0]
    waits = []

    def wait(s):
        waits.append(s)
        now[0] += s

    src = WalkSource(path, realtime=True, wait=wait, clock=lambda: now[0])
    first = src.read(1000, 1.0)
    assert first.n == 1 and first.arrival[0] == 100.0  # t = 0 is due at once
    assert src.read(1000, 1.0).n == 0 and waits == [pytest.approx(0.005)]
    now[0] += 0.0201  # four more periods
    s = src.read(1000, 1.0)
    assert s.n == 5
    np.testing.assert_allclose(s.arrival, 100.0 + s.t)  # each at its due time


def test_csv_file_source_reads_the_file_and_counts_bad_lines(sim_walk, sim_lines, tmp_path):
    walk, _ = sim_walk
    lines = sim_lines
    bad = ["garbage\n", "1,2,3\n", "\n", lines[5].replace(",", ",x", 1)]
    f = tmp_path / "rec.csv"
    f.write_text("".join(lines[:3] + bad + lines[3:]))
    src = CsvFileSource(f, walk.array)
    with pytest.warns(WalkFormatWarning, match=r"rec.csv, row 4: 3 field\(s\), the header has 60"):
        s = read_all(src)
    assert_same_samples(s, walk)
    assert src.bad_lines == 3 and len(src.bad_examples) == 3  # the blank line is no sample
    assert src.ended == "end of input"
    src.close()


def test_csv_file_source_stops_at_a_step_back_in_time_after_the_samples_before_it(
    sim_walk, sim_lines, tmp_path
):
    walk, _ = sim_walk
    lines = sim_lines
    f = tmp_path / "rec.csv"
    f.write_text("".join(lines[:101] + [lines[50]] + lines[101:]))
    src = CsvFileSource(f, walk.array)
    parts = []
    with pytest.raises(WalkFormatError, match=r"column 't', row 101: t must be strictly"):
        while (s := src.read(30, 0.05)) is not None:
            parts.append(s)
    np.testing.assert_array_equal(Samples.concat(parts).t, walk.t[:100])
    src.close()


def test_followed_file_is_read_as_it_grows_and_ends_after_the_idle_timeout(
    sim_walk, sim_lines, tmp_path
):
    walk, _ = sim_walk
    data = "".join(sim_lines).encode()
    f = tmp_path / "rec.csv"
    f.write_bytes(b"")
    done = threading.Event()
    # The idle timeout runs on a clock that stands still while the writer writes (the source
    # must wait for the lines, however slow the writer) and runs 1 s a call once it is done.
    ticks = [0.0]

    def clock():
        ticks[0] += 1.0 if done.is_set() else 0.0
        return ticks[0]

    def writer():
        rng = np.random.default_rng(0)
        i = 0
        with open(f, "ab") as out:
            while i < len(data):
                n = int(rng.integers(1, 5000))  # pieces that split lines anywhere
                out.write(data[i : i + n])
                out.flush()
                i += n
        done.set()

    src = CsvFileSource(f, walk.array, follow=True, idle_timeout=5.0, clock=clock)
    thread = threading.Thread(target=writer)
    thread.start()
    s = read_all(src, chunk=100)
    thread.join()
    assert_same_samples(s, walk)
    assert src.ended == "idle timeout (5 s without data)"
    src.close()


def test_followed_file_that_shrinks_stops_the_stream(sim_walk, sim_lines, tmp_path):
    walk, _ = sim_walk
    f = tmp_path / "rec.csv"
    f.write_text("".join(sim_lines[:200]))
    src = CsvFileSource(f, walk.array, follow=True, idle_timeout=60.0)
    got = 0
    while got < 199:
        got += src.read(10_000, 0.05).n
    assert got == 199
    f.write_text("".join(sim_lines[:20]))
    with pytest.raises(WalkFormatError, match="shrank"):
        src.read(10_000, 0.05)
    src.close()


def test_stdin_source_reads_lines_from_a_stream(sim_walk, sim_lines):
    walk, _ = sim_walk
    src = StdinSource(walk.array, io.BytesIO("".join(sim_lines).encode()))
    assert_same_samples(read_all(src, chunk=64), walk)
    assert src.ended == "end of input"


def test_a_header_with_a_byte_order_mark_and_crlf_lines_are_read(sim_walk, sim_lines):
    walk, _ = sim_walk
    text = "\ufeff" + "".join(line.replace("\n", "\r\n") for line in sim_lines[:30])
    s = read_all(StdinSource(walk.array, io.BytesIO(text.encode())))
    np.testing.assert_array_equal(s.t, walk.t[:29])
    np.testing.assert_array_equal(s.acc, walk.acc[:29])


def test_an_empty_input_has_no_header():
    src = StdinSource(SINGLE, io.BytesIO(b""))
    with pytest.raises(WalkFormatError, match=r"stdin: no header line \(end of input\)"):
        read_all(src)
