# Workstation half of the split graph (docker/compose.yaml): the sim and the MPC teacher as a
# silent reference (fly:=false); the policy node runs in the onboard container on the same
# ROS domain and alone publishes /cmd_vel.
description: sim + teacher (fly:=false); the policy runs elsewhere on the same domain
until: sim
nodes:
  sim:
    module: orbit_sim.node
    params:
      mode: realtime
      # the onboard policy node's image subscription; with --record pass
      # --set sim.wait_for_subscribers=2 so that the recorder is waited for too
      wait_for_subscribers: 1
  teacher:
    module: orbit_mpc.node
    params:
      fly: false
      use_sim_time: true
