# The camera heading turned onboard, as on a real drone: the sim applies the yaw rate of the
# MAVROS setpoints (camera_yaw: command) instead of its own image tracker; the tracker node
# computes it from the camera image (tracker/cmd_yaw_rate), and the bridge sends it as the
# setpoints' angular z (yaw_source: tracker) with the policy's velocity. policy -> /cmd_vel ->
# bridge; tracker -> tracker/cmd_yaw_rate -> bridge; bridge -> MAVROS setpoints -> sim.
# Unshielded, as fly-mavros. The launcher gives the tracker the sim scene's camera and tracker
# kind; tracker.tracker=appearance flies the colour-free tracker in any scene, started from the
# operator's box (tracker.operator_box; default a centred box).
description: sim (MAVROS input, commanded camera yaw) + policy + tracker + bridge (mavros, yaw from the tracker), realtime
until: sim
nodes:
  sim:
    module: orbit_sim.node
    params:
      mode: realtime
      cmd_input: mavros
      camera_yaw: command
  policy:
    module: orbit_policy.node
    params:
      checkpoint: ""
      cmd_vel_topic: cmd_vel
      use_sim_time: true
  tracker:
    module: orbit_policy.tracker_node
    params:
      use_sim_time: true
  bridge:
    module: orbit_policy.bridge_node
    params:
      output: mavros
      yaw_source: tracker
      command_timeout: 0.45
      use_sim_time: true
