# "Swap the trainer for inference" on one machine, one command, from the repository root:
#
#   ORBIT_CHECKPOINT=/runs/<run>/best.safetensors docker compose -f docker/compose.yaml up
#   (a run writes best.safetensors and last.safetensors)
#
# export      (workstation image, one-shot) writes the ONNX artifact into the volume `models`
#             (ORBIT_CHECKPOINT unset: the committed default policy; ../runs is mounted at /runs);
# workstation (workstation image) runs the sim and the MPC teacher (fly:=false, reference only);
# policy      (onboard image) runs the policy node on the ONNX artifact (-> /policy/cmd_vel);
# shield      (onboard image, orbit-shield) limits it by the LiDAR and alone flies /cmd_vel.
#
# All use one ROS domain (ROS_DOMAIN_ID, default 0) with LOCALHOST discovery over the host's
# network and IPC namespaces, so Fast DDS may use shared memory between the containers.
# See docs/deploy.md for two machines (SUBNET discovery) and images larger than 84x84.
name: orbit

x-ros-env: &ros-env
  ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
  ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST

services:
  export:
    image: orbit-workstation
    build:
      context: ..
      dockerfile: docker/Dockerfile.workstation
    command: ["export", "--checkpoint", "${ORBIT_CHECKPOINT:-}", "--format", "onnx",
              "--out", "/models/policy.onnx"]
    volumes:
      - models:/models
      - ../runs:/runs:ro

  workstation:
    image: orbit-workstation
    command: ["launch", "/etc/orbit/sim-teacher.yaml", "--no-status",
              "--domain-id", "${ROS_DOMAIN_ID:-0}", "--discovery", "LOCALHOST"]
    environment: *ros-env
    network_mode: host
    ipc: host
    stop_grace_period: 15s
    depends_on:
      export:
        condition: service_completed_successfully

  policy:
    image: orbit-onboard
    build:
      context: ..
      dockerfile: docker/Dockerfile.onboard
    environment: *ros-env
    volumes:
      - models:/models:ro
    network_mode: host
    ipc: host
    stop_grace_period: 5s
    depends_on:
      export:
        condition: service_completed_successfully

  shield:
    image: orbit-onboard
    entrypoint: ["orbit-shield"]
    command: ["--ros-args", "-p", "use_sim_time:=true"]
    environment: *ros-env
    network_mode: host
    ipc: host
    stop_grace_period: 5s
    depends_on:
      - policy

volumes:
  models:
