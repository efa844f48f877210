# The wider-berth distribution (margin.yaml) with a GRU after the image trunk: memory of the
# boxes the camera has passed (results/general/blind_spot.md: the feed-forward policy's
# collisions are with boxes out of its 90° image at contact, last seen 1-9 steps earlier).
# Each update trains 8 sequences of 16 steps (after an 8-step burn-in); with the experiment's
# 4 updates per round, one round every 4 steps keeps the update cost per environment step
# near the feed-forward runs' on this CPU (a GRU update costs ~3.5x a batch-64 one), at half
# their replay ratio (128 against 256 replayed steps per environment step).
# orbit experiment general --seeds 0 --jobs 1 --train-config results/general/margin_gru.yaml \
#   --runs runs/general_gru --out results/general_gru
train:
  scenes: random
  teacher_margin: 0.5
  generator:
    near_orbit_share: 0.2
    approach_share: 0.35
    orbit_block_share: 0.25
ddpg:
  batch_size: 8
  train_every: 4
policy:
  recurrent: gru
