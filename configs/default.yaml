# Small default: `make -j2 all` runs the whole pipeline (maps to report, a one-minute GNN training) in under 2 minutes on 2 cores.
seed: 0
robot:
  radius: 10.0
  margin: 2.0
scenario:
  comm_range: 700.0      # d_l
  sensing_range: 80.0    # d_s (reach tolerance d_s / 8 = 10)
  horizon_train: 500     # H
  horizon_eval: 600
  comm_interval: 20      # H0
maps:
  width: 700.0
  height: 700.0
  max_robots: 15
  sets:
    train: {kind: grid, count: 12, seed: 1}
    test: {kind: grid, count: 6, seed: 2}
    irregular: {kind: irregular, count: 6, seed: 3}
rollout:                 # defaults of `gnnnav expert rollout` and `gnnnav rollout`
  robots: [5]
  episodes: 20
  horizon: 500
learn:
  robots: 5
  hidden: 64
  pretrain_envs: 96      # D
  dagger_envs: 8         # D'
  rounds: 3              # I
  epochs: 5              # E
  pretrain_epochs: 40    # the loss falls from ~1.0 to ~0.13 in under a minute
  batch: 8               # 2.2x the samples/s of batch 2 on one core
  ema_decay: 0.0        # a one-minute run is too short for a weight average to help (RR 0.51 with 0.999, 0.60 without)
  val_episodes: 100      # GNN alone on unseen instances after every round (train_log.jsonl, best.pt; SE of SR <= 0.05)
evaluate:
  robots: [5]
  episodes: 20
  seed: 0
  comm_ranges: [100, 200, 400, 700]   # d_l values of `gnnnav evaluate --sweep` (Fig. 6)
  sweep_robots: [5]
