"""The simulator: robot models (``robots``), modulators (``modulators``), the collision judge,
seeded instances, the step loop (``loop``) and seeded rollouts of a policy (``rollout``)."""
