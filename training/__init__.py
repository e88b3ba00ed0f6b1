"""Training and export of the learned stance detector (needs the ``train`` extra: lightning, onnx).

``python -m training fit --config configs/detector/tcn.yaml`` trains (LightningCLI);
``python -m training export --ckpt CKPT --out models/stance_detector.onnx`` exports the ONNX
model and its card; ``python -m training latency MODEL`` times onnxruntime;
``python -m training downstream`` scores trajectories (EKF, smoother) on the pyshoe walks with
each stance source. This package imports pdr; pdr never imports it.
"""
