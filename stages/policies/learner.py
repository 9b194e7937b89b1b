"""The learner drives, a memoryless expert labels (registry name ``learner``): DAgger's
on-policy rollouts (``learn.dagger_policy: learner``).

Algorithm 3 as written blends the two controls per step, u = (1 - beta) u_gnn + beta u_expert.
With beta near 1 for dozens of rounds the blend stays on the expert's path, so the states the
GNN gets wrong alone are never visited (the learner issue: its rounds were in effect more epochs
on expert data). Here the GNN alone drives its episodes and the expert only labels each state.
The label must not depend on the history, because the history is the learner's: a stateful
expert riding along keeps an assignment and routers chosen for where the learner was, and it
disagreed with a memoryless one in 15% of GNN states against 2.8% of its own. So the labeller
``forget``s before every step and answers as a fresh Graph-CAPT would at those positions.
"""

from __future__ import annotations

from dataclasses import replace

from stages.policies.expert import CaptParams, ExpertBatch
from stages.policies.gnn import GNNController, GNNPolicy


class LearnerController:
    """The GNN's controls; the memoryless expert's waypoints as ``expert_waypoints``."""

    name = "learner"

    def __init__(self, gnn: GNNController, labeller: ExpertBatch):
        self.gnn, self.labeller = gnn, labeller

    @property
    def expert_waypoints(self):
        return self.labeller.waypoints

    def controls(self, x, active):
        self.labeller.forget()
        self.labeller.controls(x, active)
        return self.gnn.controls(x, active)


class LearnerPolicy:
    """The GNN's weights driving, labelled by a memoryless expert."""

    name = "learner"

    def __init__(self, gnn: GNNPolicy):
        self.gnn = gnn

    def controller(self, config, plans, targets, graphs) -> LearnerController:
        return LearnerController(self.gnn.controller(config, plans, targets, graphs),
                                 ExpertBatch(plans, targets, replace(CaptParams.from_config(config),
                                                                     keep_parked=config.learn.dagger_keep_parked)))
