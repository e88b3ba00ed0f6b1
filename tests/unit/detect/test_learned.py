import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdr.detect.features import FEATURE_NAMES
from pdr.detect.onnx_detector import OnnxStanceDetector
from pdr.errors import PdrError

REPO = Path(__file__).resolve().parents[3]
RATE = 200.0


@pytest.fixture(scope="module")
def random_model(tmp_path_factory):
    """A randomly initialised small network exported with a card: (onnx path, LightningModule)."""
    torch = pytest.importorskip("torch")
    from training.export import build_card, export_onnx
    from training.model import StanceDetectorModule

    module = StanceDetectorModule(hidden=8, dilations=(1, 2, 4), lookahead=3).eval()
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in module.parameters():  # larger than default init: outputs spread over (0, 1)
            p.copy_(0.5 * torch.randn(p.shape, generator=gen))
    c = len(FEATURE_NAMES)
    rng = np.random.default_rng(0)
    data = {
        "rate_hz": RATE, "feature_window": 20, "feature_mean": rng.normal(size=c).tolist(),
        "feature_std": rng.uniform(0.5, 2.0, c).tolist(), "train_walks": [], "val_walks": [],
    }  # fmt: skip
    out = tmp_path_factory.mktemp("model") / "m.onnx"
    export_onnx(module.net, out)
    card = build_card(module, data, {}, out, 18, 0.5, None)
    out.with_suffix(".json").write_text(json.dumps(card))
    return out, module


def readings(n, k=1, seed=0):
    rng = np.random.default_rng(seed)
    tau = np.arange(n) / RATE
    moving = ((tau % 1.0) > 0.4)[:, None, None]
    gyr = moving * 3 * np.sin(2 * np.pi * tau)[:, None, None]
    acc = moving * 5 * np.cos(3 * np.pi * tau)[:, None, None]
    gyr = gyr + 0.02 * rng.standard_normal((n, k, 3))
    acc = acc + 0.1 * rng.standard_normal((n, k, 3))
    acc[..., 2] -= 9.81  # z down, as the pyshoe IMU
    return tau, gyr, acc, np.repeat(np.eye(3)[None], k, axis=0)


def test_onnx_matches_torch_whole_and_chunked(random_model):
    import torch

    path, module = random_model
    det = OnnxStanceDetector(path)
    t, gyr, acc, r_sb = readings(700)
    x = det.features(gyr, acc, r_sb)
    with torch.no_grad():
        p_torch = torch.sigmoid(module.aligned(torch.from_numpy(x)[None]))[0].numpy()
    assert p_torch.std() > 0.05  # a non-trivial output to compare
    np.testing.assert_allclose(det.predict_proba(t, gyr, acc, r_sb), p_torch, atol=1e-5)
    stream = det.stream(r_sb)
    chunks = [stream.push(gyr[i : i + 64], acc[i : i + 64]) for i in range(0, 700, 64)]
    np.testing.assert_allclose(np.concatenate([*chunks, stream.flush()]), p_torch, atol=1e-5)


def test_onnx_graph_has_dynamic_batch_and_time(random_model):
    import onnxruntime as ort
    import torch

    path, module = random_model
    rng = np.random.default_rng(2)
    for shape in [(1, 10), (3, 257)]:
        x = rng.standard_normal(shape + (len(FEATURE_NAMES),)).astype(np.float32)
        (p,) = ort.InferenceSession(str(path)).run(None, {"features": x})
        with torch.no_grad():
            expected = torch.sigmoid(module(torch.from_numpy(x))).numpy()
        np.testing.assert_allclose(p, expected, atol=1e-5)


@pytest.mark.parametrize("chunk", [1, 7, 50, 333])
def test_streaming_equals_whole_sequence(random_model, chunk):
    det = OnnxStanceDetector(random_model[0])
    t, gyr, acc, r_sb = readings(500, k=2, seed=1)
    gyr[200:210, 0] = np.nan
    whole = det.predict_proba(t, gyr, acc, r_sb)
    stream = det.stream(r_sb)
    parts = [stream.push(gyr[i : i + chunk], acc[i : i + chunk]) for i in range(0, 500, chunk)]
    parts.append(stream.flush())
    assert sum(len(p) for p in parts[:-1]) == 500 - det.lookahead
    np.testing.assert_allclose(np.concatenate(parts), whole, atol=1e-5)
    with pytest.raises(RuntimeError, match="flushed"):
        stream.push(gyr[:1], acc[:1])


def test_inference_is_deterministic(random_model):
    t, gyr, acc, r_sb = readings(300)
    a = OnnxStanceDetector(random_model[0]).predict_proba(t, gyr, acc, r_sb)
    b = OnnxStanceDetector(random_model[0], num_threads=2).predict_proba(t, gyr, acc, r_sb)
    np.testing.assert_array_equal(a, b)


def test_imports_and_predicts_without_torch(random_model):
    path = random_model[0]
    code = (
        "import sys\n"
        "sys.modules['torch'] = None  # any import of torch now fails\n"
        "import numpy as np\n"
        "from pdr.detect.onnx_detector import OnnxStanceDetector\n"
        f"det = OnnxStanceDetector({str(path)!r})\n"
        "t = np.arange(300) / 200.0\n"
        "gyr = np.sin(np.arange(900.0)).reshape(300, 1, 3)\n"
        "acc = np.cos(np.arange(900.0)).reshape(300, 1, 3) + [0, 0, 9.81]\n"
        "import json\n"
        "print(json.dumps(det.predict_proba(t, gyr, acc, np.eye(3)[None]).tolist()))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout
    t = np.arange(300) / 200.0
    gyr = np.sin(np.arange(900.0)).reshape(300, 1, 3)
    acc = np.cos(np.arange(900.0)).reshape(300, 1, 3) + [0, 0, 9.81]
    expected = OnnxStanceDetector(path).predict_proba(t, gyr, acc, np.eye(3)[None])
    np.testing.assert_array_equal(np.array(json.loads(out), dtype=np.float32), expected)


def test_walk_at_another_rate_is_refused_with_a_hint(random_model):
    det = OnnxStanceDetector(random_model[0])
    t, gyr, acc, r_sb = readings(400)
    with pytest.raises(PdrError, match=r"sampled at 100 Hz .* resample .*pdr\.data\.resample"):
        det.predict_proba(t * 2.0, gyr, acc, r_sb)
    det.predict_proba(t * 1.04, gyr, acc, r_sb)  # within 5 %: accepted as it is


def test_resample_true_runs_the_model_at_its_rate(random_model):
    det = OnnxStanceDetector(random_model[0])
    t, gyr, acc, r_sb = readings(800)
    t400 = np.arange(1599) / 400.0  # the same motion at 400 Hz: even samples are the 200 Hz ones

    def fine(x):
        cols = [np.interp(t400, t, c) for c in x.reshape(800, -1).T]
        return np.stack(cols, axis=1).reshape((1599,) + x.shape[1:])

    p400 = det.predict_proba(t400, fine(gyr), fine(acc), r_sb, resample=True)
    assert p400.shape == (1599,)
    np.testing.assert_allclose(p400[::2], det.predict_proba(t, gyr, acc, r_sb), atol=1e-6)


def test_model_and_card_must_belong_together(random_model, tmp_path):
    path = tmp_path / "m.onnx"
    path.write_bytes(random_model[0].read_bytes() + b"\0")
    path.with_suffix(".json").write_text(random_model[0].with_suffix(".json").read_text())
    with pytest.raises(PdrError, match="sha256"):
        OnnxStanceDetector(path)
    with pytest.raises(PdrError, match="not found"):
        OnnxStanceDetector(tmp_path / "none.onnx")


def test_shipped_model_detects_stance_on_a_validation_walk(shared_data):
    from pdr.data.io import read_walk
    from pdr.detect.scores import score_stance
    from pdr.resources import model_path

    det = OnnxStanceDetector(model_path("stance_detector.onnx"))
    assert det.rate_hz == RATE and det.card["parameters"] <= 50_000
    with pytest.warns():  # pyshoe's jittery time stamps are reported
        walk = read_walk(shared_data / "pyshoe_vicon" / "2017-11-22-11-22-03")  # validation
    p = det.predict_proba(walk.t, walk.gyr, walk.acc, walk.array.r_sb, gravity=walk.gravity())
    f1 = score_stance(walk.t, p >= det.threshold, walk.stance).f1
    assert f1 > 0.80  # 0.816 measured with the shipped model (models/README.md)


def test_shipped_model_gives_a_good_ekf_trajectory_on_a_validation_walk(shared_data):
    from pdr.data.io import read_walk
    from pdr.detect.registry import detect_stance
    from pdr.ekf import ekf_trajectory
    from pdr.metrics import evaluate

    with pytest.warns():  # pyshoe's jittery time stamps are reported
        walk = read_walk(shared_data / "pyshoe_vicon" / "2017-11-22-11-22-03")  # validation
    armse = evaluate(walk, ekf_trajectory(walk, detect_stance(walk, "learned").stance))
    # 0.036 m measured (the walk's own per-trial-tuned labels: 0.035 m; models/README.md)
    assert armse["armse_2d_m"] < 0.04
