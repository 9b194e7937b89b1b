# Car fine-tune for 15 cars with random start headings (issue 34): models/car-assign.pt's weights, trained
# again on expert episodes at 5 and 15 cars that start facing seeded random directions
# (scenario.start_heading: random, the default), then learner rounds at 15 cars: the GNN drives and the
# memoryless car expert labels the states it reaches (DAgger, Algorithm 3).
# make finetune FT_CONFIG=recipes/finetune-car-dagger.yaml FT_FROM=models/car-assign.pt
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
  carry_costs: false     # configs/car.yaml's expert with carried costs and held hidden nodes taught the GNN less:
  hold_hidden: false     # 15-car validation 0.51 and 0.54 against 0.62 (README, Car-like robots)
  unjam: false           # as configs/car.yaml
  enter_relays: false    # as configs/car.yaml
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
  route_passes: 64       # the field: routers and targets relay route distances (stages/nn/model.py)
  route_prior: -4.0      # as recipes/finetune-assign.yaml
  route_target: assigned # each travelling car's field leads to its target in the relayed assignment
  robot_mix: [5, 15]     # expert episodes at 5 and 15 cars, alternately
  pretrain_envs: 1000
  dagger_envs: 300       # D': new environments per round, all driven by the GNN alone (gamma 0)
  dagger_policy: learner # rounds > 0: the GNN drives, a memoryless expert labels (as configs/paper.yaml)
  dagger_robots: [15]    # ... at 15 cars, where its failures are
  dagger_keep_parked: true
  dagger_lr: 0.0002
  rounds: 3              # learner rounds at 15 cars after the expert data
  gamma: 0.0
  epochs: 2              # E
  pretrain_epochs: 6     # from models/car-assign.pt's weights (--from), a few passes
  lr: 0.0002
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
