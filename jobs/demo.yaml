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
  # tau_phys on the CPU with a tiny training budget (the paper's defaults want a GPU: 512 worlds,
  # 2000 PPO updates); see jobs/cluster.yaml for GPU settings
  physics:
    resources: {num_cpus: 1}
    sim: {device: cpu}
    ppo: {num_envs: 4, max_iterations: 2, minibatch_size: 32, actor_hidden: [256, 256], critic_hidden: [256, 256]}
  export: {resources: {num_cpus: 1}}
retries: {max_attempts: 3, backoff_s: 0.5}
