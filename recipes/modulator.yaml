# models/modulator.pt, the learned modulator N_M (issue 34; docs/end-to-end.md): ORCA's answers on expert
# episodes, then four DAgger rounds in which the robots move with the previous N_M (no shield) while ORCA
# labels, and the loss on closing faster than the shield's rule (nm.safety, nm.safety_clearance).
# configs/paper.yaml's robot, scenario and LiDAR; every command takes --config recipes/modulator.yaml.
#   gnnnav maps generate --set train --out train.h5 && gnnnav routers build --maps train.h5 --out train_r.h5
#   M="--maps train.h5 --routers train_r.h5"; S="--samples 375000"; C="--config recipes/modulator.yaml"
#   gnnnav modulator dataset $C $M --samples 750000 --shard 0/2 --out d0.h5       # and --shard 1/2 --out d1.h5: ORCA drives
#   D="--dataset d0.h5 --dataset d1.h5"
#   gnnnav modulator train $C $D --safety 100 --epochs 30 --out nm0.pt                               (*)
#   gnnnav modulator dataset $C $M $S --shard 0/2 --seed 3001 --drive nm0.pt --out r1_0.h5           # and 1/2: r1_1.h5
#   D="$D --dataset r1_0.h5 --dataset r1_1.h5"; gnnnav modulator train $C $D --safety 100 --epochs 30 --out nm1.pt   (*)
#   gnnnav modulator dataset $C $M $S --shard 0/2 --seed 3002 --robots 5,15,15 --drive nm1.pt --out r2_0.h5   # and 1/2
#   D="$D --dataset r2_0.h5 --dataset r2_1.h5"; gnnnav modulator train $C $D --epochs 30 --out nm2.pt                (*)
#   gnnnav modulator dataset $C $M $S --shard 0/2 --seed 3003 --robots 5,15,15 --drive nm2.pt --out r3_0.h5   # and 1/2
#   D="$D --dataset r3_0.h5 --dataset r3_1.h5"; gnnnav modulator train $C $D --epochs 30 --out nm3.pt                (*)
#   gnnnav modulator dataset $C $M $S --shard 0/2 --seed 3004 --robots 5,15,15 --drive nm3.pt --out r4_0.h5   # and 1/2
#   D="$D --dataset r4_0.h5 --dataset r4_1.h5"; gnnnav modulator train $C $D --out models/modulator.pt   # 4.5 M samples
# (*) the intermediate models kept the shield's clearance in the loss: run them with a copy of this file
# whose nm has safety_clearance: 0.5 to rebuild them exactly; the last one keeps 2 (4 deadlocked).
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
lidar:
  beams: 64
  range: 80.0
nm:
  safety: 300.0
  safety_clearance: 2.0
  epochs: 20
