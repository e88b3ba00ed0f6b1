"""The stance network (a causal dilated TCN) and its LightningModule.

The network maps normalized features ``(B, T, C)`` (``pdr.detect.features``) to per-sample logits
``(B, T)``. It is causal: output ``t`` depends on features ``t - receptive_field + 1 .. t`` only
(left zero padding in every layer), and is trained to give the stance probability of sample
``t - lookahead``: a fixed look-ahead of ``lookahead`` samples (the detector's latency).
"""

from __future__ import annotations

import time

import lightning as L
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from pdr.detect.features import FEATURE_NAMES
from training.metrics import SCORE_NAMES, mean_scores, walk_scores


class CausalBlock(nn.Module):
    """``x + W1 relu(conv_dilated(x))``: a residual block with left padding only."""

    def __init__(self, channels: int, kernel_size: int, dilation: int):
        super().__init__()
        self.pad = (kernel_size - 1) * dilation
        self.conv = nn.Conv1d(channels, channels, kernel_size, dilation=dilation)
        self.mix = nn.Conv1d(channels, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x: (B, H, T)`` → ``(B, H, T)``."""
        return x + self.mix(F.relu(self.conv(F.pad(x, (self.pad, 0)))))


class StanceTCN(nn.Module):
    """Causal dilated 1-D CNN: features ``(B, T, C)`` → stance logits ``(B, T)``.

    Receptive field ``1 + (kernel_size - 1) * sum(dilations)`` samples.
    """

    def __init__(
        self,
        in_channels: int = len(FEATURE_NAMES),
        hidden: int = 32,
        kernel_size: int = 3,
        dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 32),
    ):
        super().__init__()
        self.inp = nn.Conv1d(in_channels, hidden, 1)
        self.blocks = nn.Sequential(*[CausalBlock(hidden, kernel_size, d) for d in dilations])
        self.out = nn.Conv1d(hidden, 1, 1)
        self.receptive_field = 1 + (kernel_size - 1) * sum(dilations)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x: (B, T, C)`` normalized features → ``(B, T)`` logits."""
        h = F.relu(self.inp(x.transpose(1, 2)))
        return self.out(self.blocks(h))[:, 0]


class StanceProbability(nn.Module):
    """The exported graph: features ``(B, T, C)`` → probabilities ``(B, T)`` (sigmoid of logits)."""

    def __init__(self, net: StanceTCN):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x: (B, T, C)`` → ``(B, T)`` in [0, 1]."""
        return torch.sigmoid(self.net(x))


class StanceDetectorModule(L.LightningModule):
    """Trains :class:`StanceTCN` with a weighted, class-balanced BCE.

    Args:
        hidden: channels of the TCN.
        kernel_size: kernel of the dilated convolutions.
        dilations: dilation of each residual block.
        lookahead: samples by which the output lags the sample it classifies.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        pos_weight: BCE weight of stance samples (None: the swing/stance ratio of the training
            data, from the data module).
        init_from: fine-tune: start from the network of this ONNX detector (e.g. the shipped
            ``models/stance_detector.onnx``), and standardize the features with the
            normalization constants of its card (the ``.json`` beside it) instead of the
            training walks' own. Its architecture, rate and feature window must be these.

    """

    def __init__(
        self,
        hidden: int = 32,
        kernel_size: int = 3,
        dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 32),
        lookahead: int = 8,
        lr: float = 3e-3,
        weight_decay: float = 1e-4,
        pos_weight: float | None = None,
        init_from: str | None = None,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.net = StanceTCN(len(FEATURE_NAMES), hidden, kernel_size, tuple(dilations))
        self.lookahead = lookahead
        self.register_buffer("pos_weight", torch.tensor(1.0 if pos_weight is None else pos_weight))
        self._val: dict[int, list[float]] = {}
        self._card = load_onnx_weights(self.net, init_from, lookahead) if init_from else None

    def setup(self, stage: str) -> None:
        """Take the class balance and a fine-tuned detector's normalization (``init_from``).

        The class balance comes from the data module where ``pos_weight`` was not given.
        """
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if self.hparams.pos_weight is None and dm is not None and stage == "fit":
            self.pos_weight.fill_(dm.negative_positive_ratio())
        if self._card is not None and dm is not None:
            card = self._card
            if card["rate_hz"] != dm.rate_hz or card["feature_window"] != dm.window:
                raise ValueError(
                    f"{self.hparams.init_from}: the detector is for {card['rate_hz']} Hz and a "
                    f"{card['feature_window']}-sample feature window, the data module for "
                    f"{dm.rate_hz} Hz and {dm.window} (set data.rate_hz / feature_window_s)"
                )
            dm.feature_mean = np.asarray(card["normalization"]["mean"])
            dm.feature_std = np.asarray(card["normalization"]["std"])

    def on_fit_start(self) -> None:
        """Start the clock of the training time recorded in checkpoints."""
        self._fit_start = time.perf_counter()

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Record the wall time since the start of fit (the model card reports it)."""
        checkpoint["train_time_s"] = time.perf_counter() - getattr(self, "_fit_start", 0.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x: (B, T, C)`` → logits ``(B, T)``; logit t classifies sample ``t - lookahead``."""
        return self.net(x)

    def aligned(self, x: torch.Tensor) -> torch.Tensor:
        """Return logits ``(B, T)`` aligned with the samples of ``x (B, T, C)``.

        Zero features are appended for the last ``lookahead`` samples, as the ONNX detector does.
        """
        pad = x.new_zeros(x.shape[0], self.lookahead, x.shape[2])
        return self(torch.cat([x, pad], dim=1))[:, self.lookahead :]

    def training_step(self, batch, batch_idx):
        """Weighted BCE on a batch of crops: ``x (B, T, C)``, labels and weights ``y, w (B, T)``."""
        x, y, w = batch
        d = self.lookahead
        # Crops are cut from inside walks: real future samples, not padding, follow each label.
        logits = self(x)[:, d:]
        y, w = y[:, : y.shape[1] - d], w[:, : w.shape[1] - d]
        loss = F.binary_cross_entropy_with_logits(
            logits, y, weight=w, pos_weight=self.pos_weight, reduction="sum"
        ) / w.sum().clamp_min(1.0)
        self.log("train_loss", loss, prog_bar=True, batch_size=x.shape[0])
        return loss

    def validation_step(self, batch, batch_idx):
        """Score a whole validation walk (one per batch) at threshold 0.5.

        The batch is ``x (1, T, C)``, labels and weights ``y, w (1, T)`` and the walk's index.
        """
        x, y, _, index = batch
        p = torch.sigmoid(self.aligned(x)[0]) >= 0.5
        label = y[0].cpu().numpy() > 0.5
        t = np.arange(len(label)) / self.trainer.datamodule.rate_hz
        scores = walk_scores(t, p.cpu().numpy(), label)
        self._val[int(index)] = [scores[k] for k in SCORE_NAMES]

    def on_validation_epoch_end(self) -> None:
        """Log F1/precision/recall and onset/offset error (s), means over validation walks.

        Under DDP each rank scored its share of the walks: the per-walk scores are gathered from
        all ranks and every walk counted once, so every rank logs the same means (what
        ModelCheckpoint monitors) whatever the number of ranks.
        """
        n = len(self.trainer.datamodule.val_walks)
        local = torch.full((n, 1 + len(SCORE_NAMES)), float("nan"))  # float32: any backend
        local[:, 0] = 0.0
        for i, values in self._val.items():
            local[i] = torch.tensor([1.0, *values])
        self._val.clear()
        ranks = self.all_gather(local.to(self.device)).reshape(-1, n, local.shape[1]).cpu()
        per_walk = []
        for i in range(n):
            seen = torch.nonzero(ranks[:, i, 0] > 0).flatten()
            if len(seen):
                per_walk.append(dict(zip(SCORE_NAMES, ranks[seen[0], i, 1:].tolist(), strict=True)))
        if not per_walk:
            return
        for name, value in mean_scores(per_walk).items():  # sync_dist: a no-op mean of equal
            self.log(f"val_{name}", value, prog_bar=name == "f1", sync_dist=True)  # values

    def configure_optimizers(self):
        """AdamW with cosine decay over the run."""
        opt = torch.optim.AdamW(
            self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay
        )
        steps = self.trainer.estimated_stepping_batches
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(int(steps), 1))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


def load_onnx_weights(net: StanceTCN, path: str, lookahead: int) -> dict:
    """Copy the weights of an exported ONNX detector into ``net``; returns its card (dict).

    The ONNX initializers carry the module's parameter names (``net.blocks.0.conv.weight``, …):
    every parameter of ``net`` must be there with its shape, and the card's look-ahead must be
    ``lookahead``; otherwise a ValueError names what differs.
    """
    import json
    from pathlib import Path

    import onnx
    from onnx import numpy_helper

    card_path = Path(path).with_suffix(".json")
    for needed in (Path(path), card_path):
        if not needed.is_file():
            raise ValueError(f"model.init_from: {needed} does not exist (the .onnx and its card)")
    weights = {
        i.name.removeprefix("net."): numpy_helper.to_array(i)
        for i in onnx.load(path).graph.initializer
    }
    state = net.state_dict()
    for name, value in state.items():
        if name not in weights or weights[name].shape != tuple(value.shape):
            got = weights[name].shape if name in weights else "missing"
            raise ValueError(
                f"{path}: parameter {name} {tuple(value.shape)} of the configured network is "
                f"{got} there: set model.hidden / kernel_size / dilations to its architecture"
            )
    net.load_state_dict({n: torch.from_numpy(weights[n].copy()) for n in state})
    card = json.loads(card_path.read_text())
    if card["lookahead"] != lookahead:
        raise ValueError(f"{path}: look-ahead {card['lookahead']}, configured {lookahead}")
    return card
