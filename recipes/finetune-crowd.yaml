# Tried, not kept (docs/scale.md, "The assigned field at a bounded cost"): its in-loop validation at 15 robots stayed
# at 0.82-0.91 against point-assign.pt's 0.99 on the same instances. Kept as the record of the run.
# A crowd fine-tune of models/point-assign.pt (issue 32, part 3): the assigned route field in its bounded form
# (learn.route_target: auction, stages/nn/auction.py) and every locality bound (docs/scale.md, Bounded
# locality). Read without training, point-assign's weights with these settings score 0.81 at 100 robots (16
# episodes) against 1.00 without the router caps (router_k, target_k): the caps are what it must learn.
# The maps alternate between the families point-assign was trained on (recipes/finetune-assign.yaml; 5 and 15
# robots) and 1400 x 1400 crowd scenes (50 and 100 robots): `maps merge --interleave` puts map i of the mix on
# even places and of the crowd set on odd ones, and learn.robot_mix [5, 50, 15, 100] gives episode e count
# e % 4 on map e % 160, so 5 and 15 robots always land on the mix, 50 and 100 on crowd scenes (trained on the
# crowd scenes alone, the model lost 0.03-0.05 at 15 robots on the paper's test maps).
# for s in grid700 grid1400 grid2100 maze random20 rooms crowd; do
#   gnnnav maps generate --config recipes/finetune-crowd.yaml --set $s --out data/crowd/$s.h5; done
# gnnnav maps merge data/crowd/{grid700,grid1400,grid2100,maze,random20,rooms}.h5 --out data/crowd/mix.h5
# gnnnav maps merge data/crowd/mix.h5 data/crowd/crowd.h5 --interleave --out data/crowd/maps.h5
# gnnnav routers build --config recipes/finetune-crowd.yaml --maps data/crowd/maps.h5 --out data/crowd/routers.h5
# gnnnav dagger --config recipes/finetune-crowd.yaml --maps data/crowd/maps.h5 --routers data/crowd/routers.h5 --from models/point-assign.pt --out data/crowd/model
seed: 0
scenario:
  horizon_train: 1500    # 100 robots in 1400 x 1400: the expert's episodes run to ~1000 steps
  horizon_eval: 2000
sim:
  max_steps: 3000
maps:
  width: 700.0
  height: 700.0
  max_robots: 15
  grids:
    cells: 32
  sets:                  # recipes/finetune-assign.yaml's families, 80 maps, and as many crowd scenes
    grid700: {kind: grid, count: 20, seed: 1}
    grid1400: {kind: grid, size: 1400, count: 10, seed: 901}
    grid2100: {kind: grid, size: 2100, count: 10, seed: 902}
    maze: {kind: maze, count: 20, seed: 908}
    random20: {kind: random, blocked: 0.2, count: 10, seed: 906}
    rooms: {kind: rooms, count: 10, seed: 907}
    crowd: {kind: grid, size: 1400, count: 80, seed: 931, max_robots: 100}  # seeds apart from configs/scale.yaml's (21, 22)
learn:                   # point-assign.pt's network (recipes/finetune-assign.yaml), so --from loads its weights
  robots: 100
  route_passes: 64
  route_prior: -4.0
  route_target: auction  # the assigned field at a bounded cost: 8 pairs a node, 16 bidding rounds
  route_k: 8
  route_rounds: 16
  hidden: 64
  aggregate: sum+max
  sense_range: 700.0
  relays: true
  loss: ce
  augment: true
  sense_k: 16            # a robot hears its 16 nearest targets
  router_k: 32           # and talks to its 32 nearest routers
  router_robots: 32      # a router hears its 32 nearest robots
  target_k: 8            # a target talks to its 8 nearest routers
  router_targets: 32     # a router hears its 32 nearest targets
  pretrain_envs: 384
  robot_mix: [5, 50, 15, 100]
  dagger_envs: 32
  dagger_robots: [15, 100]  # e % 2: 15 robots on the mix, 100 on crowd scenes
  rounds: 4
  pretrain_epochs: 4
  epochs: 2
  lr: 0.0002
  batch: 1
  ema_decay: 0.999
  val_episodes: 100
  val_robots: 15         # on these maps, whose even places hold at most 15 robots
  seed: 0
