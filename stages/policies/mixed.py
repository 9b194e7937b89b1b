"""DAgger's mixed policy M((1 - beta) u_gnn + beta u_expert) of Algorithm 3 (registry name ``dagger``)."""

from __future__ import annotations

from stages.policies.expert import CaptParams, ExpertBatch
from stages.policies.gnn import GNNController, GNNPolicy


class MixedController:
    """DAgger's M((1 - beta) u_gnn + beta u_expert); the expert labels every state."""

    name = "dagger"

    def __init__(self, expert: ExpertBatch, gnn: GNNController, beta: float):
        self.expert, self.gnn, self.beta = expert, gnn, beta

    @property
    def expert_waypoints(self):
        return self.expert.waypoints

    def controls(self, x, active):
        ue, a = self.expert.controls(x, active)
        ug, _ = self.gnn.controls(x, active)
        return (1 - self.beta) * ug + self.beta * ue, a


class MixedPolicy:
    """The GNN's weights and the expert, blended at ``beta``."""

    name = "dagger"

    def __init__(self, gnn: GNNPolicy, beta: float):
        self.gnn, self.beta = gnn, beta

    def controller(self, config, plans, targets, graphs) -> MixedController:
        return MixedController(ExpertBatch(plans, targets, CaptParams.from_config(config)),
                               self.gnn.controller(config, plans, targets, graphs), self.beta)
