# The paper scene in a random look for half the episodes (orbit_sim.generator.LookSampler:
# subject shape and colours, boxes, ground, sky, light, distractors, camera effects; the rest in
# the paper's own look), with every augmentation on the minibatch images (docs/visual.md).
# orbit train --scene paper --episodes 100 --seed 0 --config results/visual/looks_aug.yaml \
#   --out runs/visual/looks_aug_s0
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
  augment: [shift, blur, color, noise]
  ou_sigma: 0.05
