# The shipped stance detector (LightningCLI; needs the train extra): from the repository root
#   python -m training fit --config configs/detector/tcn.yaml
# (a few minutes on one CPU thread). Relative paths below (runs/tcn) are relative to the working
# directory; from elsewhere pass this file's full path. Then:
#   python -m training export --ckpt runs/tcn/checkpoints/final.ckpt --out models/stance_detector.onnx
# The checkpoint is that of the last epoch (a fixed schedule): the validation walks are scored
# every epoch for the log only, never to pick a checkpoint (issue 12: they are for the report).
#   python -m training downstream --out runs/tcn/downstream.json   (trajectory errors)
# Any key can be overridden: --trainer.max_epochs 5, --data.sim.walks 0, ...
# Scale-out (Lightning DDP; every rank reads all walks, trains on its own share of each epoch's
# samples_per_epoch crops, and scores its share of the validation walks, gathered before
# logging; batch_size is per rank, so the effective batch is ranks x batch_size):
#   one machine, 4 GPUs:  --trainer.accelerator gpu --trainer.devices 4 --trainer.strategy ddp
#   2 CPU processes:      --trainer.accelerator cpu --trainer.devices 2 --trainer.strategy ddp
#   2 nodes x 8 GPUs: the same command on every node, with
#     MASTER_ADDR=node0 MASTER_PORT=29500 NODE_RANK=<0|1> in the environment and
#     --trainer.accelerator gpu --trainer.devices 8 --trainer.num_nodes 2 --trainer.strategy ddp
#   (or under torchrun / SLURM srun, which Lightning detects).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 25
  log_every_n_steps: 8
  default_root_dir: runs/tcn
  enable_progress_bar: false
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/tcn
      name: logs
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: runs/tcn/checkpoints
        filename: final
        monitor: null   # keep the last epoch's weights
        save_last: false
model:
  hidden: 32
  kernel_size: 3
  dilations: [1, 2, 4, 8, 16, 32]
  lookahead: 8
  lr: 0.003
  weight_decay: 0.0001
  pos_weight: null
data:
  data_dir: null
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
    walks: 3
    val_walks: 1
    presets: [random, stairs]
    speeds: [slow, normal, fast, run]
    duration_s: 30.0
    rates: [100.0, 200.0, 400.0]
    biases: [paper-like, calibrated, none]
    weight: 0.5
    seed: 1000
