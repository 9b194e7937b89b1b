# The paper's scale (section VII): 1000 grid-like 700 x 700 scenes, 500 train / 500 test,
# plus an irregular test set; d_l = 700, d_s = 80, H = 500 (600 at test), H0 = 20.
seed: 0
robot:
  radius: 10.0
  margin: 2.0
scenario:
  comm_range: 700.0
  sensing_range: 80.0
  horizon_train: 500
  horizon_eval: 600
  comm_interval: 20
maps:
  width: 700.0
  height: 700.0
  max_robots: 15
  sets:
    train: {kind: grid, count: 500, seed: 1}
    test: {kind: grid, count: 500, seed: 2}
    irregular: {kind: irregular, count: 500, seed: 3}
rollout:                 # defaults of `gnnnav expert rollout` and `gnnnav rollout`
  robots: [3, 5, 7, 9, 11, 13, 15]
  episodes: 100
  horizon: 500
learn:
  robots: 5              # trained on 5 robots (Tables III-V)
  hidden: 64
  aggregate: sum+max     # Eq. 2's sum plus the messages' element-wise max (stages/nn/model.py)
  sense_range: 700.0     # robots hear the targets they see within d_l (README, The learner)
  relays: true           # router edges' polyline vertices are routers too: every expert waypoint is a sender
  loss: ce               # which sender is the waypoint, cross-entropy; the robot drives to the argmax
  augment: true          # every episode in one of the 8 symmetries of the square, drawn per step
  pretrain_envs: 1500    # D; the paper's 500 (more expert data beat DAgger rounds here: README, The learner)
  dagger_envs: 300       # D': new environments per round, all driven by the GNN alone (gamma 0)
  rounds: 6              # I; validation SR at 15 robots 0.77 (round 0) 0.85 0.88 0.90 0.90 0.94 0.92 (README, The learner)
  dagger_policy: learner # rounds > 0: the GNN drives, a memoryless expert labels (not Algorithm 3's per-step blend)
  dagger_robots: [15]    # ... at 15 robots, where its failures are
  dagger_keep_parked: true  # the labeller leaves robots on targets there: the GNN never names an occupied target
  dagger_lr: 0.0002      # fine-tuning, so the on-policy rounds do not wash out round 0
  gamma: 0.0             # beta = gamma^r: 1 in round 0 (the expert), 0 after
  epochs: 2              # E
  pretrain_epochs: 60    # round 0: the expert data alone, trained to convergence (the paper uses E)
  lr: 0.001
  batch: 2
  ema_decay: 0.999      # rollouts, validation and best.pt use the weights' moving average
  val_episodes: 300      # GNN alone on 300 unseen instances after every round (SE of SR ~0.026): best.pt is chosen on these
  val_robots: 15         # at 15 robots (~70 s): at 5, a model with 0.42 at 15 validated 0.98, the shipped one (0.63) 0.97
  seed: 4                # the shipped model's run: round 0 scored 15-robot SR 0.80 on 300 new instances of the training maps (seeds 0, 1, 2 and D = 3000: 0.32-0.77)
evaluate:                # Tables III-V and Fig. 6 (section VII)
  robots: [3, 5, 7, 9, 11, 13, 15]
  episodes: 100
  seed: 7
  comm_ranges: [100, 200, 400, 700]
  sweep_robots: [5]
