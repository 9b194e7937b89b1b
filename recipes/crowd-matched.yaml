# The crowd model (issue 32, third part): point-assign.pt's weights (the disk default) with the route field's
# bounded form (learn.route_target: matched, stages/nn/route.py) and every locality bound a crowd needs
# (docs/scale.md, Bounded locality), trained on expert episodes of 50 and 100 robots in 1400 x 1400 grid
# scenes, then DAgger rounds at 100 robots with the per-step blend (beta 0.5, 0.25, 0.125).
# Read without training, these bounds cost point-assign.pt nothing at 15 robots (0.98 against 0.99, 300
# episodes) but at 100 robots it reaches 1 of 8 (docs/scale.md).
# gnnnav maps generate --config recipes/crowd-matched.yaml --set train --out data/crowd/maps.h5
# gnnnav routers build --config recipes/crowd-matched.yaml --maps data/crowd/maps.h5 --out data/crowd/routers.h5
# gnnnav dagger --config recipes/crowd-matched.yaml --maps data/crowd/maps.h5 --routers data/crowd/routers.h5 --from models/point-assign.pt --out data/crowd/matched
seed: 0
scenario:
  horizon_train: 2000    # 100 robots in 1400 x 1400: the expert's episodes run to ~1200 steps
  horizon_eval: 2000
sim:
  max_steps: 3000
maps:
  max_robots: 100
  sets:
    train: {kind: grid, size: 1400, count: 20, seed: 931}  # seeds apart from configs/scale.yaml's (21, 22)
learn:                   # the network of point-assign.pt (recipes/finetune-assign.yaml), so --from loads its weights
  robots: 100
  robot_mix: [50, 100]
  route_passes: 64
  route_prior: -4.0
  route_target: matched  # 4 proposal rounds (learn.route_rounds): O(1) numbers per node and exchange
  hidden: 64
  aggregate: sum+max
  sense_range: 700.0
  relays: true
  loss: ce
  augment: true
  sense_k: 8             # a robot hears its 8 nearest targets
  router_k: 32           # and its 32 nearest routers (relays included); 8 cost 0.99 -> 0.58 at 15 robots untrained
  router_robots: 16      # a router hears its 16 nearest robots
  target_k: 8            # a target talks to its 8 nearest routers
  router_targets: 16     # a router hears its 16 nearest targets
  pretrain_envs: 96
  pretrain_epochs: 4
  lr: 0.0002
  rounds: 3
  dagger_envs: 8
  dagger_robots: [100]
  dagger_policy: blend
  gamma: 0.5
  epochs: 2
  dagger_lr: 0.0001
  batch: 1
  ema_decay: 0.999
  val_episodes: 8
  val_robots: 100
  seed: 0
