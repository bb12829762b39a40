#!/usr/bin/env bash
# Human fit (issue #6) and object tracker (issue #7) timings on the GPU machine (device tool `run`).
#
# The machine has Python 3.12 + torch (CUDA), opencv, scipy, pillow, pyyaml, requests, safetensors (KINDS.md's
# package list; not yet seen by this script: call 1's probe prints them), but no warp-lang, pydantic, trimesh,
# roma or anny, no body-model cache, no network. The fit and the tracker need cv2 and scipy (perception.mediapipe
# and the tracker's crops import cv2, geometry.metrics scipy); av, ray, pyarrow, ai_edge_litert, mcap, pxr,
# jsonschema are not needed (checked with an import blocker). What travels
# (all git-ignored, each carry <= 64 MiB with the working tree):
#   .relay1, .relay2, .relay3  warp-lang (CUDA build only, no warp-clang), pydantic, trimesh, ... as for
#                              tools/device_physics.sh (python3 ../shared/device/prepare.py ...;
#                              ../shared/device/assemble.py copied to .relay3/)
#   .relay4/anny.tar.xz        the body model, cut to what the fit and the occluder read: anny's *.py,
#                              its dist-info, data/keypoints/coco.pth, and Anny's cache entry
#                              v14/build_compact_model_data_*.safetensors (with it nothing else under
#                              data/ is read; without it Anny rebuilds from ~100 MB of data/, minutes):
#                                mkdir -p /tmp/annymin/site /tmp/annymin/cache/v14
#                                (cd .venv/lib/python3.11/site-packages && find anny -name '*.py' -not -path 'anny/examples/*' \
#                                   | tar cf - -T - | tar xf - -C /tmp/annymin/site && cp -r anny-0.6.2.dist-info /tmp/annymin/site/ \
#                                   && mkdir -p /tmp/annymin/site/anny/data/keypoints && cp anny/data/keypoints/coco.pth /tmp/annymin/site/anny/data/keypoints/)
#                                cp ~/.cache/anny/v14/build_compact_model_data_*.safetensors /tmp/annymin/cache/v14/
#                                (cd /tmp/annymin && tar cf - site cache | xz -6 > .relay4/anny.tar.xz)
#                              plus .relay4/roma-1.8.0-py3-none-any.whl (pip download --no-deps --only-binary=:all:
#                              --python-version 3.12 --implementation cp roma==1.8.0 -d .relay4/)
#   .relay5                    the inputs, built here (keypoints need the MediaPipe models, the cases the renderer):
#                                python tools/bench.py human-fit --prepare-only --inputs .relay5/human_fit.npz --frames 1500
#                                python tools/bench.py object-track --prepare-only --inputs .relay5/object --frames 90 --size 640x480
#                              (dumbbell_squat.mp4 played forwards and backwards to 1,500 frames; lift/box static and
#                              carry/box hand-held, 90 frames each at 640x480, with the renderer's masks and the template)
#   (.relay6, .relay7          opencv-python-headless / scipy cp312 wheels, only if call 1's probe says they are missing)
#
# Calls (back to back: the machine stays warm ~30 s after a call; if it was given back, start again at call 1):
#   call 1: carry [".relay1"]  command: mkdir -p /root/stash && cp .relay1/* /root/stash/ && bash tools/device_stages.sh probe
#   call 2: carry [".relay2"]  command: mkdir -p /root/stash && cp .relay2/* /root/stash/
#   (only if the probe says cv2 / scipy are missing: carry [".relay6"] / [".relay7"]  command:
#    python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .relay6/*.whl   (.relay7/*.whl))
#   call 3: carry [".relay3", ".relay4", ".relay5"]
#           command: FIT_TIMEOUT=200 TRACK_TIMEOUT=180 CPU_FIT_TIMEOUT=120 bash tools/device_stages.sh
#   (optional) call 4: carry [".relay3"]  command: BENCH_TIMEOUT=480 TRAIN_SECONDS=100 TRAIN_SEQUENCES=2 bash tools/device_physics.sh
# Two calls instead of three (what the fit and the tracker need fits one carry once the physics wheels stay behind):
#   .relay10 = .relay2's warpso.zst.part.ab + pydantic-*.whl (no newton / mujoco / pyopengl: the stages do not import them)
#   call 1: as above; call 2: carry [".relay10", ".relay3", ".relay4", ".relay5"] (~63 MB with the working tree)
#           command: mkdir -p /root/stash && cp .relay10/* /root/stash/ && FIT_TIMEOUT=200 TRACK_TIMEOUT=150 bash tools/device_stages.sh
# Or fit first, tracker second, so that the first call measures something on its own (each start may be refused):
#   .relay11 = .relay3's warp_py.tar.zst, zstandard-*.whl and assemble.py
#   call 1: carry [".relay10", ".relay11", ".relay4", ".relay5", ".relay8"] (~62 MB)
#           command: mkdir -p /root/stash && cp .relay10/* .relay11/* .relay8/* /root/stash/ && cp -r .relay5 /root/stash/relay5
#                    && FIT_TIMEOUT=200 bash tools/device_stages.sh fit-only
#   call 2: carry [".relay1"]  command: cp .relay1/* /root/stash/ && INPUTS=/root/stash/relay5 TRACK_TIMEOUT=150 bash tools/device_stages.sh track-only
# Tracker only, the new tree against an older one side by side (.relay9/old/hahoi_batch: git archive <commit> hahoi_batch
# | tar x -C .relay9/old), after calls 1 and 2: carry [".relay3", ".relay4", ".relay5", ".relay9"]
#   command: OLD_TREE=.relay9/old TRACK_TIMEOUT=120 bash tools/device_stages.sh track-only
#   (add TRACK_CONFIG='{"tracker": {"render_size": 64}}' to time the new tree with other settings as well)
# Fit only, in one call (when device time is short): Anny falls back to torch LBS skinning without warp, and the
# fit needs neither trimesh nor warp, so .relay8 (pydantic, pydantic-core, annotated-types, typing-inspection
# wheels, copied from .relay1-3) replaces .relay1-3:
#   carry [".relay4", ".relay5", ".relay8"]  command: FIT_TIMEOUT=200 bash tools/device_stages.sh fit-only
# Results: the JSON lines of the output (the last line of each bench) and $OUT/human_fit.log, $OUT/object_track_{new,old}_{1,2}.log
# ("partial ..." lines as each part finishes), $OUT/human_fit_cpu.log with CPU_FIT_TIMEOUT > 0.
# Knobs: FIT_TIMEOUT (s, default 240), TRACK_TIMEOUT (s, default 200), TRACK_PROFILE (N > 0: after the new tree's first
# timed run, profile its last case and log the N costliest functions), CPU_FIT_TIMEOUT (s, 0 = skip the fit on
# the machine's CPU cores), FIT_FRAMES (default 1500), FIT_REPEATS (default 2), FIT_DEVICE / TRACK_DEVICE (default
# cuda / cuda:0; cpu for a dry run elsewhere). Keep the call under 600 s.
set -o pipefail
OUT=${OUT:-/tmp/out}
INPUTS=${INPUTS:-.relay5}  # the prepared inputs (a copy under /root/stash when a later call no longer carries .relay5)
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1

if [ "$1" = probe ]; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 - <<'EOF'
import importlib, sys
print("python", sys.version.split()[0])
for m in ["numpy", "torch", "cv2", "scipy", "PIL", "yaml", "requests", "safetensors", "pydantic", "trimesh", "roma",
          "warp", "anny", "jsonschema", "fsspec", "pyarrow", "av", "zstandard", "typing_extensions"]:
    try:
        mod = importlib.import_module(m)
        print(f"probe {m} {getattr(mod, '__version__', 'ok')}")
    except Exception as e:
        print(f"probe {m} MISSING ({type(e).__name__}: {e})")
EOF
  exit 0
fi

# 1. warp & co. (reused when an earlier call on this warm machine assembled them)
if [ "$1" = fit-only ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .relay8/*.whl 2>&1 | grep -v "already exists"
elif [ ! -f /tmp/site/warp/bin/warp.so ]; then
  if [ -d .relay3 ]; then find .relay3 -maxdepth 1 -type f -exec cp {} /root/stash/ \; || exit 1; fi
  python3 /root/stash/assemble.py /root/stash /tmp/site || exit 1
fi
for w in .relay6/*.whl .relay7/*.whl; do  # contingency wheels, when carried
  [ -f "$w" ] && python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site "$w"
done
# 2. the body model and roma
if [ ! -d /tmp/annymin/site/anny ]; then
  mkdir -p /tmp/annymin && python3 -c "import tarfile; tarfile.open('.relay4/anny.tar.xz').extractall('/tmp/annymin')" || exit 1
fi
[ -d /tmp/annymin/site/roma ] || python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/annymin/site .relay4/roma-*.whl
export PYTHONPATH=/tmp/annymin/site:/tmp/site:$PWD ANNY_CACHE_DIR=/tmp/annymin/cache
if [ "$1" = fit-only ]; then
  python3 -c "import torch, anny, roma, pydantic, cv2, scipy; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(), 'cv2', cv2.__version__)" || exit 1
else
  python3 -c "import warp, torch, anny, roma, pydantic, trimesh, cv2, scipy; print('warp', warp.__version__, 'torch', torch.__version__, 'cuda', torch.cuda.is_available(), 'cv2', cv2.__version__)" || exit 1
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader

# 3. issue #6: the fit of 1,500 frames on CUDA (an untimed 100-frame fit first)
if [ "$1" != track-only ]; then
  timeout "${FIT_TIMEOUT:-240}" python3 tools/bench.py human-fit --inputs "$INPUTS/human_fit.npz" --device "${FIT_DEVICE:-cuda}" \
      --frames "${FIT_FRAMES:-1500}" --warmup-frames 100 --repeats "${FIT_REPEATS:-2}" 2>&1 | tee "$OUT/human_fit.log"
  echo "human-fit exit ${PIPESTATUS[0]}"
fi
[ "$1" = fit-only ] && exit 0

# 4. issue #7: tracker frames/s at 640x480 on cuda:0 (10 untimed frames first: Warp kernel compilation);
#    with OLD_TREE (a folder holding an older hahoi_batch/), that tree's tracker too, alternating, for a ratio
#    with TRACK_CONFIG (ObjectConfig overrides as JSON), the new tree once more with them (label "cfg")
for run in 1 2; do
  for label in new ${TRACK_CONFIG:+cfg} ${OLD_TREE:+old}; do
    tree=; config=()
    [ "$label" = old ] && tree=$OLD_TREE
    [ "$label" = cfg ] && config=(--config "$TRACK_CONFIG")
    [ "$label" = new ] && [ "$run" = 1 ] && [ "${TRACK_PROFILE:-0}" -gt 0 ] && config+=(--profile "$TRACK_PROFILE")
    PYTHONPATH=${tree:+$PWD/$tree:}$PYTHONPATH timeout "${TRACK_TIMEOUT:-200}" python3 tools/bench.py object-track --inputs "$INPUTS/object" \
        --device "${TRACK_DEVICE:-cuda:0}" --warmup 10 "${config[@]}" 2>&1 | grep -v -e '^Module ' | tee "$OUT/object_track_${label}_$run.log" | tail -1
    echo "object-track $label run $run exit ${PIPESTATUS[0]}"
  done
  [ -z "${OLD_TREE:-}${TRACK_CONFIG:-}" ] && break
done

# 5. (optional) the same fit on this machine's CPU cores, for comparison
if [ "${CPU_FIT_TIMEOUT:-0}" -gt 0 ]; then
  timeout "$CPU_FIT_TIMEOUT" python3 tools/bench.py human-fit --inputs "$INPUTS/human_fit.npz" --device cpu \
      --frames "${FIT_FRAMES:-1500}" 2>&1 | tee "$OUT/human_fit_cpu.log"
  echo "human-fit cpu exit ${PIPESTATUS[0]}"
fi
