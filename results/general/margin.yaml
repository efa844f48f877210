# The blocking distribution (blocking.yaml) with a training teacher that keeps 0.5 m more
# clearance from every obstacle (TrainConfig.teacher_margin): the MPC passes the dev suite's
# approach box at 0.81 m instead of 0.35 m, so a student's imitation error still clears it.
# orbit experiment general --seeds 0 --train-config results/general/margin.yaml \
#   --runs runs/general_margin --out results/general_margin
train:
  scenes: random
  teacher_margin: 0.5
  generator:
    near_orbit_share: 0.2
    approach_share: 0.35
    orbit_block_share: 0.25
