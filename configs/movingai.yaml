# Benchmark maps (make movingai, benchmarks/bench_movingai.py; docs/benchmark-maps.md): the packaged
# defaults, plus routers within reach of every part of an open room. Algorithm 1 keeps the fewest routers
# that see the whole free space, so a 1920 x 1920 open window gets one router, 1357 from its corners and
# beyond d_l = 700: robots there hear nothing. With routers.cover_range 350 every triangle centroid and
# corner of the free space sees a router within 350 (stages/scenes/routers.py, routers_within_range).
# Measured: the default disk model at 15 robots on two open and two den520d windows, 24 episodes:
# SR 0.625 without, 1.000 with.
routers:
  cover_range: 350.0
