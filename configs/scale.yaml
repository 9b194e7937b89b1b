# Scale scenarios (make scale, benchmarks/bench_scale.py): the expert and the shipped GNN (trained on
# 5 robots in 700 x 700 scenes) with 100, 300 and 1000 robots. Scenes grow with the crowd: 1400 x 1400
# for 100-300 robots, 2400 x 2400 for 1000; otherwise the paper's settings (configs/paper.yaml).
seed: 0
robot:
  radius: 10.0
  margin: 2.0
scenario:
  comm_range: 700.0
  sensing_range: 80.0
  horizon_train: 500
  horizon_eval: 1500
  comm_interval: 20
sim:
  max_steps: 3000
maps:
  width: 700.0
  height: 700.0
  max_robots: 15
  sets:
    s1400: {kind: grid, count: 4, seed: 21, size: 1400, max_robots: 300}
    s2400: {kind: grid, count: 2, seed: 22, size: 2400, max_robots: 1000}
rollout:
  robots: [100, 300]
  episodes: 4
  horizon: 1500
# the shipped model's settings (configs/paper.yaml): the policy reads learn.* at run time
learn:
  robots: 5              # trained on 5 robots (Tables III-V)
  hidden: 64
  aggregate: sum+max     # Eq. 2's sum plus the messages' element-wise max (stages/nn/model.py)
  sense_range: 700.0     # robots hear the targets they see within d_l (README, The learner)
  relays: true           # router edges' polyline vertices are routers too: every expert waypoint is a sender
  loss: ce               # which sender is the waypoint, cross-entropy; the robot drives to the argmax
  augment: true          # every episode in one of the 8 symmetries of the square, drawn per step
  pretrain_envs: 1500    # D; the paper's 500 (more expert data beat DAgger rounds here: README, The learner)
  dagger_envs: 10        # D'
  rounds: 0              # I; round 0 only (configs/paper.yaml adds six learner-driven rounds at 15 robots)
  gamma: 0.94
  epochs: 5              # E
  pretrain_epochs: 60    # round 0: the expert data alone, trained to convergence (the paper uses E)
  lr: 0.001
  batch: 2
  ema_decay: 0.999      # rollouts, validation and best.pt use the weights' moving average
  val_episodes: 300      # GNN alone on 300 unseen instances after every round (SE of SR ~0.026): best.pt is chosen on these
  val_robots: 15         # at 15 robots (~70 s): at 5, a model with 0.42 at 15 validated 0.98, the shipped one (0.63) 0.97
  seed: 1                # the shipped model's run (learn.seed 0 and 2 of the same recipe: 15-robot SR 0.63 and 0.68 on unseen maps)
evaluate:
  robots: [100, 300]
  episodes: 4
  seed: 7
capt:
  # the expert's crowd rules (stages/policies/expert.py, docs/scale.md; off by default, where the shipped models
  # learned its labels without them): on fresh seeds of these scenes they fixed 8 of 9 stalls, broke none
  handoff_passing: true  # a stalled robot hands off to a stalled robot on its target, as to a parked one
  spare_stuck: true      # a robot that backed away and could not move (a wall behind it) is spared the next
                         # time; its blocker backs away instead
  count_after_yield: true  # a robot backing away after taking a parked robot's target is not stalled: its
                           # stall count starts afresh when it is done
  hold_ahead: true       # a robot that lost sight of the path point further on it headed for, seeing only a node
                         # behind it, keeps heading on while it nears it: robots rocked between the two for good
