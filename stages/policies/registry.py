"""Policies by name: a ``PolicySpec`` is plain data (it pickles), so a rollout task can name
its policy and be rebuilt in another process; ``build_policy`` turns it into a policy
object (``stages.sim.rollout.Policy``).

Builders import their module on first use, so choosing the expert never imports torch.
A new policy is a module with a policy class and a builder: registered with ``register_policy``
(in this process), as an entry point of ``gnnnav.policies`` or by its import path ``module:builder``
(``stages/plugins.py``), each of which ``--policy`` accepts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from stages.errors import GnnnavError


@dataclass(frozen=True)
class PolicySpec:
    """``name`` from the registry; ``checkpoint`` the weights' file for learned policies;
    ``params`` the policy's own settings (``dagger``: ``beta``)."""

    name: str
    checkpoint: str | None = None
    params: dict = field(default_factory=dict)


def _expert(spec: PolicySpec):
    from stages.policies.expert import ExpertPolicy

    return ExpertPolicy()


def _greedy(spec: PolicySpec):
    from stages.policies.greedy import GreedyPolicy

    return GreedyPolicy()


def _gnn(spec: PolicySpec):
    from stages.policies.gnn import GNNPolicy

    if spec.checkpoint is None:
        raise GnnnavError(f"policy {spec.name} needs a checkpoint (train one with gnnnav dagger)")
    return GNNPolicy.from_checkpoint(spec.checkpoint)


def _dagger(spec: PolicySpec):
    from stages.policies.mixed import MixedPolicy

    if "beta" not in spec.params:
        raise GnnnavError("policy dagger needs params beta (the expert's share, 0..1)")
    return MixedPolicy(_gnn(spec), float(spec.params["beta"]))


def _learner(spec: PolicySpec):
    from stages.policies.learner import LearnerPolicy

    return LearnerPolicy(_gnn(spec))


POLICIES: dict[str, Callable[[PolicySpec], object]] = {"expert": _expert, "greedy": _greedy, "gnn": _gnn, "dagger": _dagger,
                                                       "learner": _learner}


def register_policy(name: str, builder: Callable[[PolicySpec], object]) -> None:
    POLICIES[name] = builder


# The default model of each robot kind (models/README.md, the model zoo): used wherever a GNN is asked for
# without a checkpoint. A model replaces its kind's default only when it is at least as good on every
# benchmark the zoo keeps.
MODELS = Path(__file__).resolve().parents[2] / "models"
DEFAULT_MODELS = {"disk": "point-assign.pt", "car": "car-dagger.pt"}


def default_checkpoint(config) -> Path:
    """The default GNN checkpoint for ``config.robot.model``."""
    kind = config.robot.model
    if kind not in DEFAULT_MODELS:
        raise GnnnavError(f"robot.model {kind}: no default model for this robot kind; pass --checkpoint (train one with gnnnav dagger)")
    path = MODELS / DEFAULT_MODELS[kind]
    if not path.exists():
        raise GnnnavError(f"{path}: the default {kind} model is not in this install (it ships in the source tree's models/); "
                          "pass --checkpoint")
    return path


def policy_builder(name: str) -> Callable[[PolicySpec], object]:
    """The builder of ``name``: a registered policy, an entry point of ``gnnnav.policies`` or an import path
    ``module:builder`` (``stages/plugins.py``)."""
    from stages import plugins

    try:
        return plugins.load("policies", name, POLICIES)
    except GnnnavError as e:
        raise GnnnavError(f"--policy: {e}") from None


def build_policy(spec: PolicySpec):
    return policy_builder(spec.name)(spec)
