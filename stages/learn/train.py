"""Supervised training of the GNN on dataset episodes (Eq. 3)."""

from __future__ import annotations

import numpy as np
import torch

from stages.learn.dataset import Batch
from stages.nn.model import NavGNN, RoundGraphs


def batch_loss(model: NavGNN, batch: Batch, scale: float) -> torch.Tensor:
    """Eq. (3), averaged over the live (robot, round) pairs of a recurrent unroll."""
    g = RoundGraphs.build(batch.pos, batch.types, batch.is_robot, batch.edges, scale)
    _, out = model.unroll(model.initial_state(batch.n_nodes), g, model.warmup_passes)
    err = ((out - batch.labels) ** 2).sum(dim=2)
    return err[batch.live].sum() / max(int(batch.live.sum()), 1)


def train_epochs(model, optimizer, data: list[dict], config, epochs: int, rng: np.random.Generator, progress=None,
                 ema: NavGNN | None = None) -> list[float]:
    """E epochs of Adam over ``data``; returns the mean loss of each epoch.

    ``ema`` (a copy of ``model``) follows the weights as an exponential moving average
    with ``learn.ema_decay`` after every step. Why: the closed-loop success of
    consecutive rounds' raw weights swings by +-0.1; on 300 expert episodes after 60
    epochs the average reached SR 0.31 / RR 0.79 on 100 held-out episodes, the raw
    weights 0.23 / 0.72.
    """
    lc = config.learn
    losses = []
    model.train()
    params, averaged = list(model.parameters()), list(ema.parameters()) if ema is not None else []
    for _ in range(epochs):
        order = rng.permutation(len(data))
        chunks = [order[i:i + lc.batch] for i in range(0, len(order), lc.batch)]
        it = progress(chunks, len(chunks), "train") if progress else chunks
        total, count = 0.0, 0
        for idx in it:
            batch = Batch([data[i] for i in idx])
            optimizer.zero_grad()
            loss = batch_loss(model, batch, model.position_scale)
            loss.backward()
            optimizer.step()
            if ema is not None:
                # Warm-up (as TensorFlow's num_updates): a short run's average must not stay at the random start.
                t = float(optimizer.state[params[0]]["step"])
                d = min(lc.ema_decay, (1 + t) / (10 + t))
                with torch.no_grad():  # the per-parameter mul_ and add_, as one multi-tensor op each
                    torch._foreach_mul_(averaged, d)
                    torch._foreach_add_(averaged, params, alpha=1 - d)
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        losses.append(total / max(count, 1))
    return losses


def new_model(config) -> NavGNN:
    torch.manual_seed(config.learn.seed)
    lc = config.learn
    return NavGNN(lc.hidden, lc.layers, lc.head_layers, lc.passes, lc.position_scale, lc.sense_range, lc.warmup_passes, lc.head,
                  config.label_reach, lc.aggregate)




def train(config, data: list[dict], epochs: int, start: dict | None = None, progress=None):
    """`gnnnav train`: ``epochs`` of Adam on ``data`` from fresh weights or a loaded checkpoint ``start``.
    Returns (model, optimizer, loss per epoch)."""
    from stages.nn.model import model_from_checkpoint

    model = model_from_checkpoint(start) if start is not None else new_model(config)
    opt = torch.optim.Adam(model.parameters(), lr=config.learn.lr)
    losses = train_epochs(model, opt, data, config, epochs, np.random.default_rng(config.learn.seed), progress)
    return model, opt, losses
