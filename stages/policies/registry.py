"""Policies by name: a ``PolicySpec`` is plain data (it pickles), so a rollout task can name
its policy and be rebuilt in another process; ``build_policy`` turns it into a policy
object (``stages.sim.rollout.Policy``).

Builders import their module on first use, so choosing the expert never imports torch.
A new policy is a module with a policy class plus one ``register_policy`` call.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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


def build_policy(spec: PolicySpec):
    if spec.name not in POLICIES:
        raise GnnnavError(f"--policy: expected one of {', '.join(sorted(POLICIES))}, got '{spec.name}'")
    return POLICIES[spec.name](spec)
