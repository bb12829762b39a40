# Demo corpus conversion on the embedded defaults, end to end, on this machine (embedded Ray).
#   hahoi-batch convert jobs/demo.yaml
# Paths are relative to this file. The demo corpus is generated on first use: synthetic specs (exact
# kinematics) and two rendered videos (320x240, with sidecars), which take the video path: human
# anchor (MediaPipe keypoints + Anny fit), object follow (masks, template, tracker), tau0, physics.
# Put your own videos (with optional <video>.json sidecars) in a directory and list it under inputs.
name: demo
corpus:
  inputs: [../out/demo-corpus]
  generate: {sequences: 8, frames: 60, fps: 30, seed: 0, videos: 2, size: 320x240}
output: ../out/demo
shard_size: 4
stages:
  ingest: {resources: {num_cpus: 1}}
  synth: {resources: {num_cpus: 1}}
  human: {resources: {num_cpus: 1}}
  object: {resources: {num_cpus: 1}}
  # tau_phys on the CPU: inverse-dynamics feed-forward + predictive sampling on MuJoCo's C engine
  # (controller mpc, two rollout threads); jobs/cluster.yaml runs the paper's PPO on GPUs
  physics:
    resources: {num_cpus: 2}
    controller: mpc
    mpc: {threads: 2}
  export: {resources: {num_cpus: 1}}
retries: {max_attempts: 3, backoff_s: 0.5}
