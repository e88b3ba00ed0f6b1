# Fine-tune the shipped stance detector on your own walks (LightningCLI; needs the train extra):
#   python -m training fit --config configs/detector/fine-tune.yaml --data.data_dir MY_WALKS
#   python -m training export --ckpt runs/fine-tune/checkpoints/final.ckpt --out my_detector.onnx
#   pdr detect WALK --detector my_detector.onnx --out stance.csv
# MY_WALKS: a folder of walk directories (docs/walk-format.md) with a `stance` column or, without
# one, reference positions (ref_x, ref_y, ref_z: labels from the reference's speed,
# training.data.reference_stance). The walks at positions 0, 5, 10, ... of the sorted folder
# names are held out for validation (scored every epoch, never used to pick the checkpoint);
# walks at another rate are resampled to the detector's 200 Hz as they are read. The network starts from models/stance_detector.onnx and keeps its card's feature
# normalization (model.init_from); every other key is that of tcn.yaml and can be overridden
# the same way (--trainer.max_epochs 5, --model.lr 3e-4, ...). Run from the repository root.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 10
  log_every_n_steps: 8
  default_root_dir: runs/fine-tune
  enable_progress_bar: false
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/fine-tune
      name: logs
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: runs/fine-tune/checkpoints
        filename: final
        monitor: null   # keep the last epoch's weights
        save_last: false
model:
  hidden: 32
  kernel_size: 3
  dilations: [1, 2, 4, 8, 16, 32]
  lookahead: 8
  lr: 0.001          # a third of the from-scratch rate: start near the shipped weights
  weight_decay: 0.0001
  pos_weight: null
  init_from: models/stance_detector.onnx
data:
  data_dir: null     # set --data.data_dir (null: the pyshoe VICON walks of shared/data)
  rate_hz: 200.0
  feature_window_s: 1.0
  crop_s: 5.0
  warmup_s: 1.7
  ignore_margin: 3
  vicon_weight: 0.5
  samples_per_epoch: 256
  batch_size: 16
  num_workers: 0
  seed: 0
  augment:
    gyr_bias: 0.02
    acc_bias: 0.2
    gyr_noise: 0.005
    acc_noise: 0.05
    scale: 0.01
    stretch: [0.85, 1.2]
  sim:
    walks: 0          # your sensor's walks only
    val_walks: 0
