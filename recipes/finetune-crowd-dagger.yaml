# models/point-crowd.pt (issue 32, part 3; docs/scale.md, "A crowd model trained with its bounds"): DAgger with the
# GNN driving at 15, 100 and 300 robots, from the six-bound reading of point-assign.pt (`git show
# f5a22c8:models/point-crowd.pt > point-crowd-reading.pt`, or `gnnnav reread models/point-assign.pt --out
# point-crowd-reading.pt` with the --set list of models/README.md), labelled by the expert with its crowd rules.
# The bounds, the auction field and its 1024 bidding rounds are in training, so the weights learn what a robot hears
# in a crowd. The maps alternate the families point-assign.pt was trained on and 1400 x 1400 crowd scenes
# (`maps merge --interleave`: map i of the mix on even places, of the crowd set on odd ones); robot_mix and
# dagger_robots [15 or 5, 100, 15, 300] give episode e count e % 4 on map e % 160, so 5 and 15 robots land on the
# mix and 100 and 300 on crowd scenes. Low learning rates and one epoch a round: the weights are already good at 15
# robots, and longer fine-tunes of them lost 0.03-0.10 there (recipes/finetune-crowd.yaml). 27 min on one core.
# for s in grid700 grid1400 grid2100 maze random20 rooms crowd; do
#   gnnnav maps generate --config recipes/finetune-crowd-dagger.yaml --set $s --out data/crowd/$s.h5; done
# gnnnav maps merge data/crowd/{grid700,grid1400,grid2100,maze,random20,rooms}.h5 --out data/crowd/mix.h5
# gnnnav maps merge data/crowd/mix.h5 data/crowd/crowd.h5 --interleave --out data/crowd/maps.h5
# gnnnav routers build --config recipes/finetune-crowd-dagger.yaml --maps data/crowd/maps.h5 --out data/crowd/routers.h5
# gnnnav dagger --config recipes/finetune-crowd-dagger.yaml --maps data/crowd/maps.h5 --routers data/crowd/routers.h5 --from point-crowd-reading.pt --out data/crowd/model
seed: 0
robot:
  radius: 10.0
  margin: 2.0
scenario:
  comm_range: 700.0
  sensing_range: 80.0
  horizon_train: 1500
  horizon_eval: 2000
  comm_interval: 20
sim:
  max_steps: 3000
maps:
  width: 700.0
  height: 700.0
  max_robots: 15
  grids:
    cells: 32
  sets:
    grid700: {kind: grid, count: 20, seed: 1}
    grid1400: {kind: grid, size: 1400, count: 10, seed: 901}
    grid2100: {kind: grid, size: 2100, count: 10, seed: 902}
    maze: {kind: maze, count: 20, seed: 908}
    random20: {kind: random, blocked: 0.2, count: 10, seed: 906}
    rooms: {kind: rooms, count: 10, seed: 907}
    crowd: {kind: grid, size: 1400, count: 80, seed: 941, max_robots: 300}  # seeds apart from configs/scale.yaml's and the evaluations'
capt:                  # the expert's crowd rules (configs/scale.yaml): the labeller at 100 and 300 robots
  handoff_passing: true
  spare_stuck: true
  count_after_yield: true
  hold_ahead: true
learn:                   # point-crowd.pt's network and bounds (models/README.md), so --from loads its weights
  robots: 100
  route_passes: 64
  route_prior: -4.0
  route_target: auction
  route_k: 8
  route_rounds: 1024     # as point-crowd.pt reads the field
  hidden: 64
  aggregate: sum+max
  sense_range: 700.0
  relays: true
  loss: ce
  augment: true
  sense_k: 16
  router_k: 16
  router_robots: 32
  target_k: 8
  router_targets: 32
  route_routers: 16
  pretrain_envs: 128     # round 0: expert episodes of 5, 100, 15 and 300 robots
  robot_mix: [5, 100, 15, 300]
  dagger_envs: 32
  dagger_policy: learner  # the GNN alone drives 1 - beta of a round's episodes: the crowd states it gets into
  dagger_robots: [15, 100, 15, 300]
  gamma: 0.5             # beta 1, 0.5, 0.25, ...: learner-driven from round 2 on
  rounds: 6
  pretrain_epochs: 1
  epochs: 1
  lr: 0.0001
  dagger_lr: 0.00005     # rounds > 0 fine-tune on their own states
  batch: 1
  ema_decay: 0.999
  val_episodes: 50
  val_robots: 15         # the in-loop check is the paper's size; crowds are measured outside (docs/scale.md)
  seed: 0
