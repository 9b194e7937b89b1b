"""Policies: the centralized expert (Graph-CAPT), the learned GNN, DAgger's mix of the two and
the greedy baseline, each a class with ``name`` and ``controller(config, plans, targets,
graphs)``, built by name through ``registry``."""

from stages.policies.registry import POLICIES, PolicySpec, build_policy, register_policy

__all__ = ["POLICIES", "PolicySpec", "build_policy", "register_policy"]
