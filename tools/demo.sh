#!/usr/bin/env bash
# The main job: convert the demo corpus end to end on the embedded defaults, then validate it.
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
# the human stage's keypoint models (MediaPipe .tflite files from the mediapipe wheel, sha256-checked;
# a no-op when cached)
hahoi-batch models pull >&2
hahoi-batch convert jobs/demo.yaml "$@"
