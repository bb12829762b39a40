# The demo job on a Ray cluster. Start the cluster first (`ray start --head` on the head node,
# `ray start --address HEAD:6379` on the workers), install hahoi-batch on every node, and put the
# corpus, output and work dir on storage every node sees (NFS, or s3:// for the corpus).
#   hahoi-batch convert jobs/cluster.yaml --address auto
name: cluster
corpus:
  inputs: [/mnt/shared/corpus]          # or s3://bucket/corpus/ (needs s3fs and credentials)
output: /mnt/shared/datasets/hahoi-v1-corpus
work_dir: /mnt/shared/work/hahoi-v1-corpus
shard_size: 64
stages:
  ingest: {resources: {num_cpus: 1, memory_mb: 2048}}
  synth: {resources: {num_cpus: 1}}
  # one GPU per physics task, 8 sequences per task trained together: 8 x 512 = 4096 Newton worlds in
  # one model (the paper's PPO defaults per sequence), so a GPU is not held by one sequence's worlds
  physics: {resources: {num_cpus: 4, num_gpus: 1, memory_mb: 16384}, controller: ppo, batch_size: 8, sim: {device: "cuda:0"}}
  export: {resources: {num_cpus: 2, memory_mb: 4096}}
  # fractional GPUs share a card; each task sees only the GPU Ray gave it (CUDA_VISIBLE_DEVICES), so
  # "cuda" is that card. A GPU task on a node without a visible CUDA device fails (SetupError).
  human: {resources: {num_cpus: 2, num_gpus: 0.25, memory_mb: 8192}, fit: {device: cuda}}
  object: {resources: {num_cpus: 2, num_gpus: 0.5, memory_mb: 8192}, device: "cuda:0"}
  contact: {resources: {num_cpus: 2, num_gpus: 0.25, memory_mb: 8192}, device: cuda}
retries: {max_attempts: 3, backoff_s: 2.0}
ray:
  address: auto
  max_in_flight: 512
progress_interval_s: 30
