# The policy flies through the flight-stack bridge: policy -> /cmd_vel -> bridge -> MAVROS
# setpoints (TwistStamped, local ENU, 20 Hz) -> sim. command_timeout 0.45 s: the zero goes out
# at most 0.45 s after the last command, so within 0.5 s of the last image whatever the phase
# of the stream (the policy answers an image in a few ms; `orbit bench failsafe`).
# Unshielded: the policy's cmd_vel_topic is set to cmd_vel (its default, policy/cmd_vel, is the
# shield's input). A shield goes between policy and bridge by dropping that line and adding the
# shield node (/policy/cmd_vel -> /cmd_vel); the bridge keeps reading /cmd_vel.
description: sim (MAVROS input) + policy + bridge (output mavros), realtime
until: sim
nodes:
  sim:
    module: orbit_sim.node
    params:
      mode: realtime
      cmd_input: mavros
  policy:
    module: orbit_policy.node
    params:
      checkpoint: ""
      cmd_vel_topic: cmd_vel
      use_sim_time: true
  bridge:
    module: orbit_policy.bridge_node
    params:
      output: mavros
      command_timeout: 0.45
      use_sim_time: true
