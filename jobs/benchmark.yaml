# Synthetic video benchmark in one command: render videos with exact ground truth (first run
# only), convert them, validate, and score the result against the ground truth.
#   hahoi-batch convert jobs/benchmark.yaml
# Paths are relative to this file. The corpus holds <id>/<id>.mp4 videos with <id>.mp4.json
# sidecars (sequence id = ground-truth id, intrinsics, object category and template); its masks.npz,
# depth.npz, camera.json and ground_truth/ are not inputs. The same corpus by hand:
#   hahoi-batch synth out/benchmark-corpus --sequences 8 --frames 90 --seed 0 --camera static
# Every stage that exists runs: human anchor, object follow (template from the sidecar), tau0,
# physics (the CPU controller, mpc). The camera is static; `bench.py human` / `bench.py object` cover the
# hand-held camera. Orbiting cameras (camera translation) are not supported by the human stage yet.
# Scoring is against the rendered ground truth: tau0 first, then tau_phys beside tau0 on the
# simulation-ready sequences; by hand:
#   hahoi-batch evaluate out/benchmark --gt out/benchmark-corpus/ground_truth [--kind physics | --physics]
name: benchmark
corpus:
  inputs: [../out/benchmark-corpus]
  include: ["*.mp4"]
  generate: {sequences: 8, frames: 90, seed: 0, render: true, size: 640x480, camera: static}
output: ../out/benchmark
evaluate_against: ../out/benchmark-corpus/ground_truth
shard_size: 16
stages:
  ingest: {resources: {num_cpus: 1}}
  synth: {resources: {num_cpus: 1}}
  human: {resources: {num_cpus: 1}}
  object: {resources: {num_cpus: 1}}
  physics: {resources: {num_cpus: 2}, controller: mpc, mpc: {threads: 2}}
  export: {resources: {num_cpus: 1}}
retries: {max_attempts: 3, backoff_s: 0.5}
