"""Time the exported detector in onnxruntime on one CPU thread.

``python -m training latency models/stance_detector.onnx [--seconds 60] [--chunk-s 0.1]``

Prints the median wall time per second of data at the model's rate, for a whole walk (features +
network) and for streaming in chunks of ``--chunk-s`` seconds. The input is random readings of
one sensor: the cost of the network does not depend on the values.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from pdr.detect.onnx_detector import OnnxStanceDetector


def measure(det: OnnxStanceDetector, seconds: float, chunk_s: float, repeats: int) -> dict:
    """Median ms per second of data, whole-walk and streamed, over ``repeats`` runs."""
    rng = np.random.default_rng(0)
    n = int(seconds * det.rate_hz)
    t = np.arange(n) / det.rate_hz
    gyr = rng.normal(0.0, 1.0, (n, 1, 3))
    acc = rng.normal(0.0, 3.0, (n, 1, 3)) + np.array([0.0, 0.0, 9.81])
    r_sb = np.eye(3)[None]
    chunk = max(int(chunk_s * det.rate_hz), 1)
    whole, streamed = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        det.predict_proba(t, gyr, acc, r_sb)
        whole.append(time.perf_counter() - t0)
        stream = det.stream(r_sb)
        t0 = time.perf_counter()
        for i in range(0, n, chunk):
            stream.push(gyr[i : i + chunk], acc[i : i + chunk])
        stream.flush()
        streamed.append(time.perf_counter() - t0)
    return {
        "seconds_of_data": seconds,
        "whole_ms_per_s": 1e3 * float(np.median(whole)) / seconds,
        "stream_chunk_s": chunk / det.rate_hz,
        "stream_ms_per_s": 1e3 * float(np.median(streamed)) / seconds,
        "threads": 1,
    }


def main(argv: list[str] | None = None) -> int:
    """Print the timing of ``model`` as JSON."""
    parser = argparse.ArgumentParser(prog="python -m training latency", description=__doc__)
    parser.add_argument("model", help="the .onnx file (its card beside it)")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--chunk-s", type=float, default=0.1)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    det = OnnxStanceDetector(args.model, num_threads=1)
    print(json.dumps(measure(det, args.seconds, args.chunk_s, args.repeats), indent=1))
    return 0
