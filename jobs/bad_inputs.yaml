# The generated bad-input corpus (hahoi_batch/synth/bad_inputs.py): 64 awkward and broken inputs.
#   python -m hahoi_batch.synth.bad_inputs out/bad-inputs    # writes corpus/ and cases.json
#   hahoi-batch convert jobs/bad_inputs.yaml
# Every input ends converted or as a recorded failure naming the file and the problem
# (job_report.json); the job itself never dies. Physics is off: the job is about inputs.
name: bad-inputs
corpus:
  inputs: [../out/bad-inputs/corpus]
output: ../out/bad-inputs/dataset
work_dir: ../out/bad-inputs/work
shard_size: 16
stages:
  ingest: {max_frames: 600}
  physics: {enabled: false}
previews: {enabled: false}
retries: {max_attempts: 2, backoff_s: 0.0}
