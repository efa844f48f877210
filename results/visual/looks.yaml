# results/visual/looks_aug.yaml without augmentation: appearance randomisation alone (the
# paper scene in a random look for half the episodes), to measure each against the other.
# orbit train --scene paper --episodes 100 --seed 0 --config results/visual/looks.yaml \
#   --out runs/visual/looks_s0
train:
  generator:
    appearance: true
    appearance_share: 0.5
policy:
  inputs: [image, shot_lag]
ddpg:
  distill_lambda: 5.0
  updates_per_step: 4
  normalise_q: true
  learning_starts: 250
  ou_sigma: 0.05
