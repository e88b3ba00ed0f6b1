"""``python -m training fit --config …`` (LightningCLI) | ``export …`` | ``latency …``.

``fit``/``validate``/… go to LightningCLI, which needs the ``train`` extra's
``jsonargparse[signatures]``. Where that is missing, ``fit --config FILE [--section.key VALUE]…``
still runs the same YAML (``seed_everything``, ``trainer`` with ``class_path``/``init_args``
loggers and callbacks, ``model``, ``data``) through :func:`fit_from_config`.

Torch runs on ``PDR_TRAIN_THREADS`` CPU threads (default 1: the development CPU is shared; on a
GPU machine the accelerator does the work).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import lightning as L
import torch
import yaml
from lightning.pytorch.cli import LightningCLI, instantiate_class
from lightning_utilities.core.imports import RequirementCache

from pdr.config import from_dict
from pdr.errors import ConfigError
from training.data import Augment, SimSpec, StanceDataModule
from training.model import StanceDetectorModule

_CLI_AVAILABLE = RequirementCache("jsonargparse[signatures]>=4.27.7")


def load_fit_config(path: str | Path, overrides: list[str]) -> dict:
    """Load the YAML config with ``--section.key VALUE`` overrides (values parsed as YAML)."""
    cfg = yaml.safe_load(Path(path).read_text()) or {}
    if len(overrides) % 2:
        raise ConfigError(f"overrides must come as '--key value' pairs: {overrides}")
    for key, value in zip(overrides[::2], overrides[1::2], strict=True):
        if not key.startswith("--"):
            raise ConfigError(f"expected '--section.key', got {key!r}")
        *parents, leaf = key[2:].split(".")
        node = cfg
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = yaml.safe_load(value)
    return cfg


def fit_from_config(cfg: dict) -> L.Trainer:
    """Train as LightningCLI would with the same config (model, data, trainer sections)."""
    unknown = set(cfg) - {"seed_everything", "trainer", "model", "data"}
    if unknown:
        raise ConfigError(f"unknown config section(s): {', '.join(sorted(unknown))}")
    L.seed_everything(cfg.get("seed_everything", 0), workers=True)
    trainer_cfg = dict(cfg.get("trainer", {}))
    if isinstance(trainer_cfg.get("logger"), dict):
        trainer_cfg["logger"] = instantiate_class((), trainer_cfg["logger"])
    trainer_cfg["callbacks"] = [instantiate_class((), c) for c in trainer_cfg.get("callbacks", [])]
    data_cfg = dict(cfg.get("data", {}))
    for key, cls in (("augment", Augment), ("sim", SimSpec)):
        if key in data_cfg:
            data_cfg[key] = from_dict(cls, data_cfg[key], f"data.{key}")
    trainer = L.Trainer(**trainer_cfg)
    trainer.fit(StanceDetectorModule(**cfg.get("model", {})), StanceDataModule(**data_cfg))
    return trainer


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the export/latency tools, LightningCLI, or :func:`fit_from_config`."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "export":
        from training.export import main as export_main

        return export_main(argv[1:])
    if argv and argv[0] == "latency":
        from training.latency import main as latency_main

        return latency_main(argv[1:])
    torch.set_num_threads(int(os.environ.get("PDR_TRAIN_THREADS", "1")))
    if _CLI_AVAILABLE:
        LightningCLI(
            StanceDetectorModule, StanceDataModule, args=argv,
            save_config_kwargs={"overwrite": True},
        )  # fmt: skip
        return 0
    if len(argv) < 3 or argv[0] != "fit" or argv[1] != "--config":
        print(
            f"{_CLI_AVAILABLE}\nwithout it only `python -m training fit --config FILE "
            "[--section.key VALUE ...]` runs",
            file=sys.stderr,
        )
        return 2
    fit_from_config(load_fit_config(argv[2], argv[3:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
