# The default disk model fine-tuned on benchmark-style scenes (issue 33, fifth part): point-assign.pt's
# weights on expert episodes in windows of MovingAI maps (32, 48 and 64 cells; 30 units per cell) cut out
# of five of the shared maps; the other four are held out for `make movingai MOVINGAI_DIR=...`.
# mkdir -p data/movingai-split/train data/movingai-split/test
# cp ../shared/maps/movingai/{den520d,ost003d,brc202d,Berlin_1_256,128x72}.map data/movingai-split/train/
# cp ../shared/maps/movingai/{lak503d,AR0603SR,Paris_1_256,empty-32-32}.map data/movingai-split/test/
# (cd benchmarks && python -c "from pathlib import Path; from bench_movingai import scenes; \
#   scenes(Path('../data/movingai-split/train'), [32, 48, 64], 4, 84, 101, Path('../data/movingai-train/scenes'))")
# gnnnav maps import data/movingai-train/scenes/*.map --out data/movingai-train/maps.h5
# gnnnav routers build --maps data/movingai-train/maps.h5 --out data/movingai-train/routers.h5
# gnnnav dagger --config recipes/finetune-movingai.yaml --maps data/movingai-train/maps.h5 \
#   --routers data/movingai-train/routers.h5 --from models/point-assign.pt --out data/movingai-train/model
seed: 0
scenario:
  horizon_train: 2000    # a 64-cell window is 1920 units a side; corridors make paths several sides long
  horizon_eval: 2000
learn:                   # the network of point-assign.pt (recipes/finetune-assign.yaml), so --from loads its weights
  robots: 5
  robot_mix: [5, 15]
  route_passes: 64
  route_prior: -4.0
  route_target: assigned
  hidden: 64
  aggregate: sum+max
  sense_range: 700.0
  relays: true
  loss: ce
  augment: true
  pretrain_envs: 300
  dagger_envs: 10
  pretrain_epochs: 3
  lr: 0.0002
  rounds: 0
  batch: 2
  ema_decay: 0.999
  val_episodes: 40
  val_robots: 15
  seed: 4
