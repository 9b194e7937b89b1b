"""Supervised training of the GNN on dataset episodes (Eq. 3)."""

from __future__ import annotations

import numpy as np
import torch

from stages.errors import GnnnavError
from stages.learn.dataset import Batch
from stages.nn.graphs import Locality
from stages.nn.model import CHOICE, NavGNN, RoundGraphs, displacement_to_label


MATCH_PX = 0.5  # a sender "is" the expert's waypoint when their clipped displacements agree this closely (float32 positions)


def batch_loss(model: NavGNN, batch: Batch, scale: float, loss: str = "mse") -> torch.Tensor:
    """The loss averaged over the live (robot, round) pairs of a recurrent unroll: Eq. (3)'s squared
    error (``mse``) or ``sender_loss`` (``ce``)."""
    g = RoundGraphs.build(batch.pos, batch.types, batch.is_robot, batch.edges, scale, model.route_passes,
                          model.route_target, model.route_rounds, route_k=model.route_k, locality=model.locality)
    live = batch.live.reshape(-1)
    if loss == "ce":
        _, h_all = model.states(model.initial_state(batch.n_nodes), g, model.warmup_passes)
        logit, free = model.head.scores(h_all, g)
        err = sender_loss(logit, free, g.head_dst, g.head_rel, batch.labels.reshape(-1, 2), model.head.reach)
    else:
        _, out = model.unroll(model.initial_state(batch.n_nodes), g, model.warmup_passes)
        err = ((out - batch.labels) ** 2).sum(dim=2).reshape(-1)
    return err[live].sum() / max(int(live.sum()), 1)


def sender_loss(logit, free, dst, rel, labels, reach: float) -> torch.Tensor:
    """Cross-entropy over which of a robot's senders (or its free point) is the expert's waypoint,
    plus the free point's squared error where no sender is.

    The squared error of a soft choice rewards hedging: between two plausible routers the mean
    of their displacements scores better than a confident wrong pick, and the robot then drives
    between them, shorter and slower (the learner issue measured steps shrinking 60 -> 47 px on
    on-policy data). Naming the sender is a classification; at run time the head takes the argmax
    (``PointerHead.pick``). Senders whose clipped displacements coincide with the label (two
    routers in one direction beyond the reach) share the probability mass (their sum is maximized).

    Shapes: logit (P,), dst (P,), rel (P, 2) the edges into robots; free (Vr, 3), labels (Vr, 2)
    label space -> (Vr,) per robot and round.
    """
    n = labels.norm(dim=1, keepdim=True)
    want = labels * n * reach  # label_to_displacement: the label's radius is sqrt(|d| / reach)
    clipped = rel * (reach / rel.norm(dim=1, keepdim=True).clamp_min(reach))
    match = ((clipped - want.index_select(0, dst)).norm(dim=1) <= MATCH_PX) & (logit > -torch.inf)  # not ``blocked``
    free_logit = free[:, 0]
    top = free_logit.detach().scatter_reduce(0, dst, logit.detach(), "amax", include_self=True)
    log_all = torch.log(torch.exp(free_logit - top).index_add(0, dst, torch.exp(logit - top.index_select(0, dst)))) + top
    named = torch.zeros_like(free_logit, dtype=torch.bool).index_fill_(0, dst[match], True)
    m = torch.where(named, torch.full_like(top, -torch.inf).scatter_reduce(0, dst[match], logit.detach()[match], "amax"), free_logit.detach())
    inside = torch.zeros_like(free_logit).index_add(0, dst[match], torch.exp(logit[match] - m.index_select(0, dst[match])))
    log_named = torch.where(named, torch.log(inside.clamp_min(1e-30)) + m, free_logit)
    free_err = ((displacement_to_label(free[:, 1:] * reach, reach) - labels) ** 2).sum(dim=1)
    return log_all - log_named + torch.where(named, torch.zeros_like(free_err), free_err)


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
            batch = Batch([symmetric(data[i], int(rng.integers(8))) if lc.augment else data[i] for i in idx])
            optimizer.zero_grad()
            loss = batch_loss(model, batch, model.position_scale, lc.loss)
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
        if not np.isfinite(losses[-1]):  # the weights are already NaN: nothing after this epoch could be saved
            raise GnnnavError(f"training epoch {len(losses)}: the loss is {losses[-1]} (diverged, or NaN in the dataset); "
                              "lower learn.lr or rebuild the dataset")
    return losses


# The 8 symmetries of the square as 2 x 2 matrices acting on row vectors: rotations by k 90 degrees, then mirrored.
SYMMETRIES = [np.array(m, np.float64) for m in ([[1, 0], [0, 1]], [[0, 1], [-1, 0]], [[-1, 0], [0, -1]], [[0, -1], [1, 0]],
                                                [[1, 0], [0, -1]], [[0, 1], [1, 0]], [[-1, 0], [0, 1]], [[0, -1], [-1, 0]])]


def symmetric(ep: dict, k: int) -> dict:
    """Dataset episode ``ep`` under symmetry k of the square (``learn.augment``).

    The network sees positions only as differences x(s) - x and the labels are displacements, so
    rotating or mirroring every position and label is the same episode in the mirrored map: the
    edges (visibility, ranges) and types do not change. Exact for any map, since the map is not an input.
    """
    if k == 0:
        return ep
    S = SYMMETRIES[k]
    return dict(ep, positions=(ep["positions"] @ S).astype(np.float32), routers=ep["routers"] @ S, targets=ep["targets"] @ S,
                labels=(ep["labels"] @ S).astype(np.float32))


def new_model(config) -> NavGNN:
    lc = config.learn
    torch.manual_seed(lc.seed)
    return NavGNN(lc.hidden, lc.layers, lc.head_layers, lc.passes, lc.position_scale, lc.sense_range, lc.warmup_passes, lc.head,
                  config.label_reach, lc.aggregate, CHOICE[lc.loss], config.reach_tolerance, lc.relays, lc.route_passes,
                  lc.route_prior, lc.route_target, Locality.of(lc), lc.route_rounds, lc.route_k)


def train(config, data: list[dict], epochs: int, start: dict | None = None, progress=None):
    """`gnnnav train`: ``epochs`` of Adam on ``data`` from fresh weights or a loaded checkpoint ``start``.
    Returns (model, optimizer, loss per epoch)."""
    from stages.nn.model import model_from_checkpoint

    model = model_from_checkpoint(start) if start is not None else new_model(config)
    opt = torch.optim.Adam(model.parameters(), lr=config.learn.lr)
    losses = train_epochs(model, opt, data, config, epochs, np.random.default_rng(config.learn.seed), progress)
    return model, opt, losses
