# results/visual/image_aug.yaml without DrQ's shift: the image-only policy reads the orbit's
# phase from where the subject sits in the image, which a shift of +-4 px blurs; blur, colour
# and noise leave it in place.
# orbit train --scene paper --episodes 200 --seed 3 --config results/visual/image_aug_noshift.yaml \
#   --out runs/visual/image_aug_noshift_s3
ddpg:
  distill_lambda: 1.0
  normalise_q: true
  learning_starts: 250
  ou_sigma: 0.1
  augment: [blur, color, noise]
