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
from stages.config import LOCALITY_KEYS, translate_legacy
from stages.errors import GnnnavError

PREDATED = {"head": "mlp", "aggregate": "sum", "loss": "mse", "relays": False, "route_passes": 0, "route_prior": 0.0,
            "route_target": "nearest"}  # learn keys that change the network, as checkpoints without them were built


def save_checkpoint(path: Path, model, optimizer, config, dagger_round: int, beta: float, extra: dict | None = None) -> None:
    write_checkpoint(path, {
        "state_dict": model.state_dict(), "optimizer": optimizer.state_dict(), "round": dagger_round, "beta": beta,
        "config": asdict(config), "gnnnav_version": GNNNAV_VERSION,
        "numpy_simd": numpy_simd(), **(extra or {}),
    })


def write_checkpoint(path: Path, ck: dict) -> None:
    """``ck`` to ``path`` whole or not at all (a torch file of weights and plain data)."""
    import torch

    buf = io.BytesIO()
    torch.save(ck, buf)
    atomic_write_bytes(path, buf.getvalue())


def torch_load(path, regenerate: str) -> dict:
    """The dict a torch checkpoint file holds, loaded weights-only (it runs no code), with every way a file can
    be wrong as one line naming ``regenerate`` (the command that writes a good one)."""
    import pickle

    import torch

    path = Path(path)
    if not path.exists():
        raise GnnnavError(f"{path}: no such checkpoint ({regenerate} writes one)")
    if path.is_dir():
        raise GnnnavError(f"{path}: is a folder, expected a checkpoint file (.pt)")
    try:
        ck = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as e:
        if "weights_only" not in str(e):  # not a torch file at all (HDF5, text)
            raise GnnnavError(f"{path}: not a readable checkpoint (not a torch file, or corrupt); rebuild it with {regenerate}") from None
        # torch's message advises weights_only=False, i.e. running whatever code the file holds: never do that
        raise GnnnavError(f"{path}: not a readable checkpoint: it holds objects other than weights and plain data (not a "
                          f"gnnnav checkpoint, or corrupt); gnnnav loads no code from a checkpoint: rebuild it with {regenerate}") from None
    except Exception as e:  # a damaged file fails deep in the unpickler with any error (IndexError, EOFError, ...)
        raise GnnnavError(f"{path}: not a readable checkpoint: truncated or corrupt ({type(e).__name__}); "
                          f"rebuild it with {regenerate}") from None
    if not isinstance(ck, dict):
        raise GnnnavError(f"{path}: holds a {type(ck).__name__}, not a checkpoint's dict; rebuild it with {regenerate}")
    return ck


def check_weights(path, state_dict, regenerate: str, hint: str) -> None:
    """``state_dict`` is a dict of finite tensors."""
    if not isinstance(state_dict, dict):
        raise GnnnavError(f"{path}: 'state_dict' is a {type(state_dict).__name__}, expected a dict of tensors; rebuild it with {regenerate}")
    bad = next((k for k, v in state_dict.items() if hasattr(v, "isfinite") and not bool(v.isfinite().all())), None)
    if bad is not None:
        raise GnnnavError(f"{path}: weight {bad} holds NaN or inf (training diverged: {hint}); rebuild it with {regenerate}")


def load_checkpoint(path: Path) -> dict:
    path = Path(path)
    ck = torch_load(path, "gnnnav dagger")
    for key in ("state_dict", "config", "round"):
        if key not in ck:
            raise GnnnavError(f"{path}: checkpoint lacks '{key}'; retrain with gnnnav dagger")
    if not isinstance(ck["config"], dict) or not isinstance(ck["config"].get("learn", {}), dict):
        raise GnnnavError(f"{path}: its 'config' is a {type(ck['config']).__name__}, expected the config sections as a dict; "
                          "retrain with gnnnav dagger")
    check_weights(path, ck["state_dict"], "gnnnav dagger", "lower learn.lr")
    ck["config"] = checkpoint_config(ck)
    return ck


def checkpoint_config(ck: dict) -> dict:
    """A checkpoint's config in today's layout (idempotent)."""
    c = translate_legacy(ck["config"])
    c["learn"] = PREDATED | c["learn"]
    return c


READ_KEYS = ("route_target", "route_rounds", "route_k", *LOCALITY_KEYS)
"""learn keys that set how a network is read, not its weights' shapes: how the route field chooses a travelling robot's
target (the four targets feed the same two inputs) and the locality bounds (stages/nn/graphs.py, Locality)."""


def reread(ck: dict, changes: dict[str, str], where: str) -> dict:
    """A copy of checkpoint ``ck`` (``load_checkpoint``) whose ``learn`` section has ``changes`` (key -> text, read as
    YAML) of ``READ_KEYS``: the same weights, read another way (``gnnnav reread``; e.g. point-assign.pt with the
    bounded auction field and locality bounds for crowds). Other keys are a GnnnavError naming ``where``; the values
    are checked as a config's are (types, ranges, and the rules that tie them to the checkpoint's route field)."""
    import yaml

    from stages.config import LearnConfig, from_dict

    config = checkpoint_config(ck)
    learn = dict(config["learn"])
    bad = next((k for k in changes if k not in READ_KEYS), None)
    if bad is not None:
        raise GnnnavError(f"{where}: learn.{bad}: not a key a checkpoint can be reread with; expected one of "
                          f"{', '.join(READ_KEYS)} (other keys change the weights: train with gnnnav dagger --from)")
    values = {k: yaml.safe_load(v) for k, v in changes.items()}
    context = {k: learn[k] for k in ("head", "route_passes", "route_prior") if k in learn}  # what the rules tie them to
    from_dict(LearnConfig, context | values, where, "learn")
    return {**ck, "config": {**config, "learn": learn | values}}
