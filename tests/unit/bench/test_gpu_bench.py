import json

import pytest
import torch

from pdr.bench import gpu_bench
from pdr.bench.smoother_bench import default_config


def test_the_check_section_compares_the_device_with_the_cpu_reference():
    records = gpu_bench.section_check(torch.device("cpu"), default_config(), quick=True)
    assert [(r["case"], r["dtype"]) for r in records] == [
        ("check/cpu", "float64"), ("check/cpu", "float64"), ("check/cpu", "float32"),
    ]  # fmt: skip
    same, single = records[1], records[2]
    assert same["max_dp_m"] == 0.0 and same["cost_rel_diff"] == 0.0  # the same computation
    assert 0.0 < single["max_dp_m"] < 1e-3 and single["status"] == ["CONVERGED"]
    assert all(r["wall_s"] > 0 and r["data_s"] > 0 and r["ate_m"] < 0.05 for r in records)
    assert "max|Δp| vs CPU float64" in gpu_bench.format_record(single)


def test_the_batch_comes_from_the_memory_model_not_a_search():
    assert gpu_bench.batch_size(100.0, torch.device("cpu")) == 4  # no device memory to size


def test_a_spent_budget_skips_sections_and_says_so(tmp_path, capsys):
    out = tmp_path / "gpu.json"
    assert (
        gpu_bench.main(["--device", "cpu", "--quick", "--budget-s", "-1", "--json", str(out)]) == 0
    )
    doc = json.loads(out.read_text())
    assert doc["schema"] == "pdr-gpu-bench/1" and doc["records"] == []
    assert doc["skipped"] == ["check", "acceptance", "array32", "batch"]
    assert "skipped (budget" in capsys.readouterr().out


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_cuda_without_a_device_is_refused(capsys):
    assert gpu_bench.main(["--device", "cuda"]) == 2
    assert "no CUDA device" in capsys.readouterr().err


def test_an_unknown_device_is_refused(capsys):
    assert gpu_bench.main(["--device", "nodevice"]) == 2
    assert "--device nodevice" in capsys.readouterr().err
