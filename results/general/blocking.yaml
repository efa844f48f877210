# A training distribution with boxes across the orbit circle (GeneratorConfig.orbit_block_share):
# the case the default distribution never draws and the dev suite's jittered paper scene holds.
# orbit train --config results/general/blocking.yaml ...; orbit scenes generate --config ...
train:
  scenes: random
  generator:
    near_orbit_share: 0.2
    approach_share: 0.35
    orbit_block_share: 0.25
