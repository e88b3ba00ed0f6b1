"""The shipped int8 stance model (``models/stance_detector_int8.onnx``) against the float32 one."""

import json
import shutil

import numpy as np
import pytest

from pdr.detect.onnx_detector import OnnxStanceDetector, sha256_file
from pdr.resources import model_path
from pdr.sim import simulate_preset

INT8 = "stance_detector_int8.onnx"


@pytest.fixture(scope="module")
def models():
    paths = model_path("stance_detector.onnx"), model_path(INT8)
    for p in paths:
        if not p.is_file():
            pytest.skip(f"the shipped model {p} is not there")
    return tuple(OnnxStanceDetector(p) for p in paths)


@pytest.fixture(scope="module", params=["single", "mimu22bt"])
def walk(request):
    return simulate_preset("random", duration=10.0, seed=2, rate=200.0, array=request.param)


def f1(p, threshold, label):
    d = p >= threshold
    return 2 * (d & label).sum() / (d.sum() + label.sum())


def test_card_describes_the_int8_file(models):
    f32, q = models
    card = json.loads(model_path(INT8).with_suffix(".json").read_text())
    assert card["sha256"] == sha256_file(model_path(INT8)) and card["onnx"] == INT8
    quant = card["quantization"]
    assert quant["source_sha256"] == f32.card["sha256"]
    assert quant["size_bytes"] == model_path(INT8).stat().st_size
    assert quant["size_bytes"] < 0.7 * model_path("stance_detector.onnx").stat().st_size
    # the same network contract: features, normalization, threshold, look-ahead
    for key in ("features", "normalization", "threshold", "lookahead", "receptive_field",
                "rate_hz", "feature_window"):  # fmt: skip
        assert card[key] == f32.card[key], key
    # the parity the card states is within the bounds
    by_thr = quant["parity"]["by_threshold"]
    assert all(abs(v["f1_diff"]) < 0.01 for v in by_thr.values())
    diff = quant["parity"]["downstream"]["median_diff_m"]
    assert abs(diff["smoother_m"]) <= 0.002 and abs(diff["ekf_m"]) <= 0.002


def test_int8_graph_holds_int8_weights(models):
    import onnx

    m = onnx.load(str(model_path(INT8)))
    size = {}
    for i in m.graph.initializer:
        kind = "weight" if i.name.endswith("weight_quantized") else "bias" if i.name.endswith(
            "bias_quantized") else None  # fmt: skip
        if kind:
            assert i.data_type == (onnx.TensorProto.INT8 if kind == "weight" else
                                   onnx.TensorProto.INT32), i.name  # fmt: skip
            size[kind] = size.get(kind, 0) + int(np.prod(i.dims))
    # every parameter of the network is in the int8 weights or the int32 biases
    assert size["weight"] + size["bias"] == models[0].card["parameters"]
    assert {"QuantizeLinear", "DequantizeLinear", "Conv"} <= {n.op_type for n in m.graph.node}


def test_int8_probabilities_are_close_to_float32_on_a_simulated_walk(models, walk):
    f32, q = models
    args = walk.t, walk.gyr, walk.acc, walk.array.r_sb
    p32, p8 = f32.predict_proba(*args), q.predict_proba(*args)
    assert p8.dtype == np.float32 and p8.shape == p32.shape
    d = np.abs(p8.astype(np.float64) - p32)
    # measured 2026-12-18: max 0.057 (K = 1), 0.092 (K = 4); mean 0.0004
    assert d.max() < 0.15 and d.mean() < 0.005, (d.max(), d.mean())
    assert p32.std() > 0.3  # a walk with stance and swing
    f_32, f_8 = f1(p32, f32.threshold, walk.stance), f1(p8, q.threshold, walk.stance)
    assert f_32 > 0.95 and abs(f_8 - f_32) < 0.01, (f_32, f_8)


def test_int8_streams_as_it_runs_on_the_whole_walk(models, walk):
    q = models[1]
    whole = q.predict_proba(walk.t, walk.gyr, walk.acc, walk.array.r_sb)
    s = q.stream(walk.array.r_sb, rate_hz=200.0)
    parts = [s.push(walk.gyr[i : i + 7], walk.acc[i : i + 7], walk.t[i : i + 7])
             for i in range(0, walk.n_samples, 7)]  # fmt: skip
    np.testing.assert_allclose(np.concatenate([*parts, s.flush()]), whole, atol=1e-4)


def test_int8_is_selected_by_its_path(models, walk):
    from pdr.detect.registry import detect_stance, is_learned

    path = str(model_path(INT8))
    assert is_learned(path)
    r = detect_stance(walk, path)
    assert r.threshold == models[1].threshold and r.detector == path
    np.testing.assert_array_equal(
        r.p_stance, models[1].predict_proba(walk.t, walk.gyr, walk.acc, walk.array.r_sb)
    )


def test_the_quantize_command_rebuilds_the_shipped_file(models, shared_data, tmp_path):
    pytest.importorskip("onnx")
    import onnxruntime

    made_with = models[1].card["quantization"]["onnxruntime"]
    if onnxruntime.__version__ != made_with:  # another quantizer may write other bytes
        pytest.skip(
            f"the file was made with onnxruntime {made_with}, not {onnxruntime.__version__}"
        )
    import onnx
    from onnx import numpy_helper

    from pdr.bench.datasets import load_walks
    from pdr.detect.scores import PYSHOE_TRAIN
    from training.quantize import quantize, walk_features

    features = walk_features(models[0], load_walks("pyshoe", PYSHOE_TRAIN, root=shared_data))
    out = tmp_path / "q.onnx"
    settings = quantize(model_path("stance_detector.onnx"), out, "static", features)
    card = json.loads(model_path(INT8).with_suffix(".json").read_text())["quantization"]
    assert {k: card[k] for k in settings} == settings
    # the same graph and parameters; not bit for bit: the activation ranges come from float32
    # convolutions, whose last bits may differ on another CPU (here the file is identical)
    made, shipped = (onnx.load(str(f)) for f in (out, model_path(INT8)))
    assert [n.op_type for n in made.graph.node] == [n.op_type for n in shipped.graph.node]
    a = {i.name: numpy_helper.to_array(i) for i in made.graph.initializer}
    b = {i.name: numpy_helper.to_array(i) for i in shipped.graph.initializer}
    assert a.keys() == b.keys()
    for name, x in a.items():
        if np.issubdtype(x.dtype, np.floating):  # scales (and float constants)
            np.testing.assert_allclose(x, b[name], rtol=1e-5, err_msg=name)
        else:  # int8 weights, int32 biases, zero points: a rounding step at most
            assert np.abs(x.astype(np.int64) - b[name].astype(np.int64)).max(initial=0) <= 1
    walk = simulate_preset("random", duration=10.0, seed=2, rate=200.0, array="single")
    args = walk.t, walk.gyr, walk.acc, walk.array.r_sb
    shutil.copy(model_path(INT8).with_suffix(".json"), out.with_suffix(".json"))  # its contract
    p_made, p_shipped = OnnxStanceDetector(out).predict_proba(*args), models[1].predict_proba(*args)
    assert np.abs(p_made - p_shipped).max() < 1e-3
