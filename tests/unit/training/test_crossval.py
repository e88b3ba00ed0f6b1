import json

import numpy as np
import pytest

pytest.importorskip("lightning")

from training import crossval  # noqa: E402


def _rows(errors: dict[str, float | None]) -> list[dict]:
    return [{"walk": n, "smoother_m": e, "ekf_m": e} for n, e in errors.items()]


def test_paired_comparison_counts_wins_and_bounds_the_median_difference():
    mine = {"a": 0.01, "b": 0.02, "c": 0.03, "d": np.inf}
    theirs = {"a": 0.02, "b": 0.02, "c": 0.05, "d": 0.04, "e": 0.01}  # e: not in mine
    cmp = crossval.paired(mine, theirs)
    assert (cmp["walks"], cmp["wins"], cmp["losses"], cmp["ties"]) == (4, 2, 1, 1)
    # differences -0.01, 0, -0.02 and a failure counted as +1 km: median -0.005
    assert cmp["median_difference_m"] == pytest.approx(-0.005)
    lo, hi = cmp["median_difference_ci90_m"]
    assert lo <= cmp["median_difference_m"] <= hi
    both_failed = crossval.paired({"a": np.inf, "b": 0.01}, {"a": np.inf, "b": 0.03})
    assert both_failed["ties"] == 1 and both_failed["median_difference_m"] == pytest.approx(-0.01)


def test_summary_counts_failures_and_leaves_them_out_of_the_mean():
    s = crossval.summarize(_rows({"a": 0.01, "b": 0.03, "c": None}), ["smoother"])["smoother"]
    assert s == {"median_m": 0.03, "mean_m": pytest.approx(0.02), "failed": 1}


def test_crossval_fits_every_fold_and_compares_with_a_baseline(tmp_path, monkeypatch, capsys):
    calls = []

    def fake_run(cmd, log):
        calls.append(cmd)
        if "pdr.bench.datasets" in cmd:  # the harness: one held-out walk per fold
            fold = int(cmd[cmd.index("--walks") + 1][4:])
            out = cmd[cmd.index("--json") + 1]
            with open(out, "w") as f:
                json.dump({"rows": _rows({f"w{fold}": 0.01 * (fold + 1)})}, f)

    monkeypatch.setattr(crossval, "_run", fake_run)
    base = tmp_path / "base"
    assert crossval.main(["--out", str(base), "--jobs", "2"]) == 0
    fits = [c for c in calls if "fit" in c]
    assert len(fits) == 5 and len(calls) == 15
    assert sorted(c[c.index("--data.hold_out_fold") + 1] for c in fits) == list("01234")
    result = json.loads((base / "crossval.json").read_text())
    assert [r["walk"] for r in result["rows"]] == [f"w{i}" for i in range(5)]
    assert result["summary"]["ekf"]["median_m"] == pytest.approx(0.03)

    calls.clear()
    new = tmp_path / "new"
    args = ["--out", str(new), "--baseline", str(base), "--", "--model.lookahead", "40"]
    assert crossval.main(args) == 0
    assert all(c[-2:] == ["--model.lookahead", "40"] for c in calls if "fit" in c)
    result = json.loads((new / "crossval.json").read_text())
    assert result["fit_args"] == ["--model.lookahead", "40"]
    assert result["baseline"]["smoother"]["ties"] == 5
    assert "0 wins, 0 losses, 5 ties" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # the folder exists: never written over
        crossval.main(["--out", str(new)])


def test_a_failing_step_names_its_log(tmp_path, monkeypatch, capsys):
    log = tmp_path / "x.log"
    with pytest.raises(RuntimeError, match="x.log"):
        crossval._run(["python", "-c", "import sys; sys.exit(3)"], log)

    def failing_fit(cmd, log):
        raise RuntimeError(f"fit exited with 1: see {log}")

    monkeypatch.setattr(crossval, "_run", failing_fit)
    assert crossval.main(["--out", str(tmp_path / "cv")]) == 1
    assert "fit.log" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # no crossval.json in the baseline folder
        crossval.main(["--out", str(tmp_path / "cv2"), "--baseline", str(tmp_path)])
    for bad in (["--jobs", "0"], ["--estimators", "kalman"]):
        with pytest.raises(SystemExit):
            crossval.main(["--out", str(tmp_path / "cv3"), *bad])
    assert not (tmp_path / "cv2").exists() and not (tmp_path / "cv3").exists()
