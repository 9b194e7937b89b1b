# Car-like robots (section VII-D, Fig. 7) at the paper's scale: configs/paper.yaml with robot.model car.
# A car is a kinematic bicycle with a 20 x 12 rectangle (stages/sim/car.py), planned as a disk of
# radius 14 >= its circumscribed radius 11.66 + the tracking error E = 2 (stages/sim/modulators/car.py).
seed: 0
robot:
  model: car
  radius: 14.0           # the disk routes and ORCA plan a car with (config check: >= circumscribed + car.track_error)
  margin: 2.0
car:
  length: 20.0
  width: 12.0
  wheelbase: 14.0
  max_steer: 0.6
  reverse_speed: 0.5
  track_error: 2.0
sim:
  modulator: car-orca
capt:
  pass_radius: 15.0      # a route node this close counts as passed: a car turning at a corner is not sent back to it
  park_radius: 5.0       # a car this close to its assigned target stops: it cannot drive onto a point off its axis, and circled it
  handoff_cone: 60.0     # a stalled car swaps targets only with a parked car ahead on its way, not one beside it (README)
  carry_costs: true      # e_ij at most last step's plus the distance moved: a router going out of sight off a corner doubled it
  unjam: false           # cars at 15, 60 episodes: 1.000 without, 0.967 with (2 timeouts; a turning car stalls beside others)
  enter_relays: false    # cars at 15, 60 episodes: 1.000 without, 0.983 with (a car keeps its route: pass_radius)
  hold_hidden: true      # a hidden next node stays the waypoint while the car nears it: one rocked at a corner, sent back and forth
scenario:
  comm_range: 700.0
  sensing_range: 80.0
  horizon_train: 500
  horizon_eval: 600
  comm_interval: 20
gnn:
  hold_parked: false     # 15 cars, car-dagger.pt, 300 episodes: 0.890 without, 0.883 with (paired -0.007 +- 0.016; docs/scale.md)
  round_interval: 10     # the GNN's rounds every 10 steps, not every H0 = 20 (its data's): a car's waypoint goes stale as
                         # it turns (car-dagger.pt, 15 cars, 300 episodes: 0.813 -> 0.890; docs/cars.md)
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
  dagger_policy: learner # rounds > 0: the GNN drives, a memoryless expert labels (as configs/paper.yaml)
  dagger_robots: [15]    # ... at 15 cars, where its failures are
  dagger_keep_parked: true
  dagger_lr: 0.0002
  rounds: 2              # I; 15-car validation SR 0.41, 0.47 after rounds 1, 2; test SR at 5 cars 0.80 -> 0.86 (models/car-paper/)
  gamma: 0.0
  epochs: 2              # E
  pretrain_epochs: 60    # round 0: the expert data alone, trained to convergence (the paper uses E)
  lr: 0.001
  batch: 2
  ema_decay: 0.999      # rollouts, validation and best.pt use the weights' moving average
  val_episodes: 300      # GNN alone on 300 unseen instances after every round (SE of SR ~0.026): best.pt is chosen on these
  val_robots: 15         # at 15 robots: 5-robot validation does not tell models apart at 15 (configs/paper.yaml)
evaluate:                # Tables III-V and Fig. 6 (section VII)
  robots: [3, 5, 7, 9, 11, 13, 15]
  episodes: 100
  seed: 7
  comm_ranges: [100, 200, 400, 700]
  sweep_robots: [5]
