# The paper's image-only distilled run (orbit experiment paper's settings, as the committed
# default policy, distilled seed 3) with every augmentation on the minibatch images: whether the
# default can keep its clean reward and gain the camera conditions (issue 17's target).
# orbit train --scene paper --episodes 200 --seed 3 --config results/visual/image_aug.yaml \
#   --out runs/visual/image_aug_s3
ddpg:
  distill_lambda: 1.0
  normalise_q: true
  learning_starts: 250
  ou_sigma: 0.1
  augment: [shift, blur, color, noise]
