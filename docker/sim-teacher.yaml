# Workstation half of the split graph (docker/compose.yaml): the sim and the MPC teacher as a
# silent reference (fly:=false); the policy node runs in the onboard container on the same
# ROS domain and publishes /policy/cmd_vel, and the shield there alone flies /cmd_vel.
description: sim + teacher (fly:=false); the policy and the shield run elsewhere on the same domain
until: sim
nodes:
  sim:
    module: orbit_sim.node
    params:
      mode: realtime
      # the onboard policy node's image subscription; with --record pass
      # --set sim.wait_for_subscribers=2 so that the recorder is waited for too
      wait_for_subscribers: 1
      # the flier (the shield) is in the other container, so the launcher does not know it
      # flies: wait for its /cmd_vel publisher before step 0, so its first answer is not lost
      wait_for_command: true
  teacher:
    module: orbit_mpc.node
    params:
      fly: false
      use_sim_time: true
