"""``python -m training fit|trajectory|export|quantize|latency|downstream|crossval …``: detectors.

``fit`` trains on the labels (LightningCLI), ``trajectory`` fine-tunes on the trajectory
(``training/trajectory.py``), ``export`` writes the ONNX model and its card, ``quantize`` its
int8 version (``training/quantize.py``), ``crossval`` compares recipes by 5-fold
cross-validation over the training walks (``training/crossval.py``).

``fit``/``validate``/… go to LightningCLI, which needs the ``train`` extra (lightning, onnx,
``jsonargparse[signatures]``). Relative paths in a config (``runs/tcn``, …) are relative to the
working directory; ``--config`` is a path like any other (the shipped one is
``configs/detector/tcn.yaml`` of the source tree).

Torch runs on ``PDR_TRAIN_THREADS`` CPU threads per process (default 1: the development CPU is
shared; on a GPU machine the accelerator does the work).
"""

from __future__ import annotations

import os
import sys

TRAIN_REQUIREMENTS = ("lightning>=2.2", "onnx>=1.15", "jsonargparse[signatures]>=4.27.7")


def missing_requirements() -> list[str]:
    """The ``train`` extra's requirements that are not installed (with the reason)."""
    try:
        from lightning_utilities.core.imports import RequirementCache
    except ImportError:  # installed with lightning
        return [f"{TRAIN_REQUIREMENTS[0]} is not installed"]
    return [str(r) for r in map(RequirementCache, TRAIN_REQUIREMENTS) if not r]


def torch_threads() -> None:
    """Run torch on ``PDR_TRAIN_THREADS`` CPU threads (default 1)."""
    import torch

    torch.set_num_threads(int(os.environ.get("PDR_TRAIN_THREADS", "1")))


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the export, quantize, latency and downstream tools, or LightningCLI."""
    args = sys.argv[1:] if argv is None else argv
    missing = missing_requirements()
    if missing:
        print(
            "python -m training needs the train extra: pip install -e '.[train]'\n"
            + "\n".join(missing),
            file=sys.stderr,
        )
        return 2
    if args and args[0] == "export":
        from training.export import main as export_main

        return export_main(args[1:])
    if args and args[0] == "quantize":
        from training.quantize import main as quantize_main

        return quantize_main(args[1:])
    if args and args[0] == "latency":
        from training.latency import main as latency_main

        return latency_main(args[1:])
    if args and args[0] == "trajectory":
        from training.trajectory import main as trajectory_main

        torch_threads()
        return trajectory_main(args[1:])
    if args and args[0] == "crossval":
        from training.crossval import main as crossval_main

        return crossval_main(args[1:])
    if args and args[0] == "downstream":
        from training.downstream import main as downstream_main

        return downstream_main(args[1:])
    from lightning.pytorch.cli import LightningCLI

    from training.data import StanceDataModule
    from training.model import StanceDetectorModule

    torch_threads()
    LightningCLI(  # argv None: LightningCLI reads sys.argv itself
        StanceDetectorModule, StanceDataModule, args=argv,
        save_config_kwargs={"overwrite": True},
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
