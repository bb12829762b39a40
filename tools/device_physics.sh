#!/usr/bin/env bash
# Physics benchmark on the GPU machine (device tool `run`), in three back-to-back calls, because the
# wheels (warp-lang, newton, mujoco, mujoco-warp, pydantic, trimesh) travel split over three carries
# of <= 64 MiB, prepared here (the versions of tools/constraints.txt; newton 1.9's MuJoCo comes as mujoco-core) by
#   python3 ../shared/device/prepare.py warp-lang==1.20.1 newton==1.9.0 mujoco-core==4.1.0 mujoco-warp==4.1.0 \
#       pydantic==2.14.4 pydantic-core==2.50.5 annotated-types typing-inspection trimesh==5.2.5
# into .relay1-3 (git-ignored),
# with ../shared/device/assemble.py copied to .relay3/. The body model (Anny, ~108 MB) does not travel:
# the inputs (humanoid specs, hulls, control-rate references of synthetic 300-frame lift / carry
# sequences) are built here first:
#
#   source .venv/bin/activate
#   python tools/bench.py physics --prepare-only --problems .relay3/problems.npz --frames 300
#
# then, with the device tool (the machine stays warm only ~30 s between calls):
#   call 1: carry [".relay1"]  command: mkdir -p /root/stash && cp .relay1/* /root/stash/
#   call 2: carry [".relay2"]  command: mkdir -p /root/stash && cp .relay2/* /root/stash/
#   call 3: carry [".relay3"]  command: bash tools/device_physics.sh
# (this script is call 3). Also put the pure-Python wheels the machine may lack into .relay3/extra/
# (pip download --no-deps for cp312: pyyaml absl-py etils fsspec importlib_resources zipp typing_extensions numpy). Results: the last JSON line of the output and $OUT/physics_bench.log
# ("partial ..." lines as each part finishes). Knobs: WORLDS, TRAIN_SECONDS (per sequence),
# TRAIN_SEQUENCES (0 = throughput only), BENCH_TIMEOUT (whole bench, s; keep the call under 600 s).
set -o pipefail
find .relay3 -maxdepth 1 -type f -exec cp {} /root/stash/ \; || exit 1
python3 .relay3/assemble.py /root/stash /tmp/site || exit 1
# Pure-Python (and numpy) dependencies the machine may lack travel in .relay3/extra; each is installed
# only when the machine's Python cannot import it, so its own numpy etc. are never shadowed.
for pair in yaml:pyyaml absl:absl_py etils:etils fsspec:fsspec importlib_resources:importlib_resources \
            zipp:zipp typing_extensions:typing_extensions numpy:numpy; do
  mod=${pair%%:*}; whl=${pair#*:}
  if ! PYTHONPATH=/tmp/site python3 -c "import $mod" 2>/dev/null; then
    echo "installing $whl (missing on this machine)"
    python3 -m pip install -q --no-index --no-deps --target /tmp/site .relay3/extra/${whl}-*.whl || exit 1
  fi
done
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
python3 -c "import warp, newton, mujoco_warp, torch; print('warp', warp.__version__, 'newton', newton.__version__, 'torch', torch.__version__)" || exit 1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
timeout "${BENCH_TIMEOUT:-540}" python3 tools/bench.py physics --problems .relay3/problems.npz --device cuda:0 \
    --worlds ${WORLDS:-512 4096 16384} --train-seconds "${TRAIN_SECONDS:-130}" --train-sequences "${TRAIN_SEQUENCES:-2}" 2>&1 \
    | grep -v -e '^Module ' -e 'linesearch iterations' -e 'To disable the print warning' | tee "${OUT:-/tmp}/physics_bench.log"
# The reference figure on the same card: MuJoCo Warp's own humanoid benchmark (its test model, no
# Newton), world physics steps per second at the same world counts (RAW=0 skips it); a world whose
# line search overflows goes on (its default aborts the whole run on the first such world).
if [[ "${RAW:-1}" == 1 ]]; then
  xml=$(python3 -c "import mujoco_warp, os; print(os.path.join(os.path.dirname(mujoco_warp.__file__), 'test_data/humanoid/humanoid.xml'))")
  for n in ${WORLDS:-512 4096 16384}; do
    echo "raw mujoco_warp humanoid, nworld $n"
    timeout 120 python3 -m mujoco_warp.testspeed "$xml" --nworld "$n" --nstep "${RAW_STEPS:-500}" --overflow_behavior continue --format short 2>&1 \
      | grep -v -e '^Module ' | tail -4 | tee -a "${OUT:-/tmp}/physics_bench.log"
  done
fi
