"""GNN checkpoints (``.pt``): weights, optimizer, DAgger round and the config that trained them.

Loaded with ``weights_only=True`` (a checkpoint runs no code). A checkpoint's config is
returned in today's layout: configs written before the sections were split are
translated (``stages.config.translate_legacy``), and learn keys a checkpoint predates
take the meaning the code had before them (``PREDATED``).
"""

from __future__ import annotations

import io
from dataclasses import asdict
from pathlib import Path

from stages.artefacts.io import GNNNAV_VERSION, atomic_write_bytes, numpy_simd
from stages.config import translate_legacy
from stages.errors import GnnnavError

PREDATED = {"head": "mlp", "aggregate": "sum", "loss": "mse", "relays": False, "route_passes": 0, "route_prior": 0.0,
            "route_target": "nearest"}  # learn keys that change the network, as checkpoints without them were built


def save_checkpoint(path: Path, model, optimizer, config, dagger_round: int, beta: float, extra: dict | None = None) -> None:
    import torch

    buf = io.BytesIO()
    torch.save({
        "state_dict": model.state_dict(), "optimizer": optimizer.state_dict(), "round": dagger_round, "beta": beta,
        "config": asdict(config), "gnnnav_version": GNNNAV_VERSION,
        "numpy_simd": numpy_simd(), **(extra or {}),
    }, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict:
    import torch

    path = Path(path)
    if not path.exists():
        raise GnnnavError(f"{path}: no such checkpoint (train one with gnnnav dagger)")
    try:
        ck = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as e:
        raise GnnnavError(f"{path}: not a readable checkpoint: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    for key in ("state_dict", "config", "round"):
        if key not in ck:
            raise GnnnavError(f"{path}: checkpoint lacks '{key}'; retrain with gnnnav dagger")
    bad = next((k for k, v in ck["state_dict"].items() if hasattr(v, "isfinite") and not bool(v.isfinite().all())), None)
    if bad is not None:
        raise GnnnavError(f"{path}: weight {bad} holds NaN or inf (training diverged: lower learn.lr); retrain with gnnnav dagger")
    ck["config"] = checkpoint_config(ck)
    return ck


def checkpoint_config(ck: dict) -> dict:
    """A checkpoint's config in today's layout (idempotent)."""
    c = translate_legacy(ck["config"])
    c["learn"] = PREDATED | c["learn"]
    return c
