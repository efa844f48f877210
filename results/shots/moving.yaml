# The generated distribution for the shot policies (docs/shots.md): 70 % of the subjects move
# (the shot suites: four of six scenes), walking a waypoint polygon or a random walk at up to
# 2 m/s under the 3 m/s limit; the shot type and its command are drawn per episode.
# orbit experiment shots --scenes random --train-config results/shots/moving.yaml \
#   --runs runs/shots_random --out results/shots_random
# orbit train --shot mix --config results/shots/moving.yaml ...
train:
  scenes: random
  generator:
    moving_share: 0.7
