# A width-32 crowd model, tried and not kept (issue 32, eleventh session; docs/scale.md, "A width-32 crowd model from
# scratch"): a cheaper crowd model, trained from fresh weights, not fine-tuned. Width 32 (point-crowd.pt: 64) and tighter bounds
# (a robot hears 8 targets and exchanges states with 8 + 8 routers, a router its 16 nearest robots), so a round at
# 1000 robots costs 0.52-0.60x point-crowd.pt's. The maps are finetune-crowd-dagger.yaml's (same sets and seeds):
# 80 family maps interleaved with 80 crowd grids of 1400 x 1400. Round 0: 128 expert episodes of 5 / 100 / 15 / 300
# robots, 25 epochs at lr 1e-3 (11 min); rounds 1-6 as finetune-crowd-dagger.yaml's, at dagger_lr 1e-4. Validation
# at 15 and 100 robots (learn.val_robots [15, 100]: even episodes on the family maps, odd on the crowd scenes).
# The run took about 35 min on one core, the other busy.
# for s in grid700 grid1400 grid2100 maze random20 rooms crowd; do
#   gnnnav maps generate --config recipes/crowd32.yaml --set $s --out data/crowd32/$s.h5; done
# gnnnav maps merge data/crowd32/{grid700,grid1400,grid2100,maze,random20,rooms}.h5 --out data/crowd32/mix.h5
# gnnnav maps merge data/crowd32/mix.h5 data/crowd32/crowd.h5 --interleave --out data/crowd32/maps.h5
# gnnnav routers build --config recipes/crowd32.yaml --maps data/crowd32/maps.h5 --out data/crowd32/routers.h5
# gnnnav dagger --config recipes/crowd32.yaml --maps data/crowd32/maps.h5 --routers data/crowd32/routers.h5 --out data/crowd32/model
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
learn:                   # point-crowd.pt's settings but for the width and four bounds (point-crowd.pt: 64; 16, 16, 32, 16)
  robots: 100
  route_passes: 64
  route_prior: -4.0
  route_target: auction
  route_k: 8
  route_rounds: 1024     # as point-crowd.pt reads the field
  hidden: 32
  aggregate: sum+max
  sense_range: 700.0
  relays: true
  loss: ce
  augment: true
  sense_k: 8
  router_k: 8
  router_robots: 16
  target_k: 8
  router_targets: 32
  route_routers: 8
  pretrain_envs: 128     # round 0: expert episodes of 5, 100, 15 and 300 robots
  robot_mix: [5, 100, 15, 300]
  dagger_envs: 32
  dagger_policy: learner  # the GNN alone drives 1 - beta of a round's episodes: the crowd states it gets into
  dagger_robots: [15, 100, 15, 300]
  gamma: 0.5             # beta 1, 0.5, 0.25, ...: learner-driven from round 2 on
  rounds: 6
  pretrain_epochs: 25    # from fresh weights
  epochs: 1
  lr: 0.001              # round 0
  dagger_lr: 0.0001
  batch: 1
  ema_decay: 0.999
  val_episodes: 40
  val_robots: [15, 100]  # even episodes at 15 robots on the family maps, odd at 100 on the crowd scenes
  seed: 0
