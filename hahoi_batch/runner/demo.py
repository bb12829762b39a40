"""The demo corpus: synthetic specs generated on first use, so a fresh clone has inputs."""

from __future__ import annotations

import json
from pathlib import Path

from hahoi_batch import atomic
from hahoi_batch.config import Job

MOTIONS = ("lift", "carry", "push", "sit")
OBJECTS = {"lift": "box", "carry": "box", "push": "box", "sit": "chair"}
ALT_OBJECTS = {"lift": "cylinder", "carry": "cylinder", "push": "chair", "sit": "chair"}


def demo_specs(n: int, frames: int, fps: float, seed: int) -> list[dict]:
    """n specs cycling through the motions, alternating objects, seeds seed, seed+1, ..."""
    specs = []
    for i in range(n):
        motion = MOTIONS[i % len(MOTIONS)]
        obj = (OBJECTS if (i // len(MOTIONS)) % 2 == 0 else ALT_OBJECTS)[motion]
        specs.append({"seed": seed + i, "motion": motion, "object": obj, "frames": frames, "fps": fps})
    return specs


def ensure_demo_corpus(job: Job, log=None) -> list[Path]:
    """Generate the job's ``corpus.generate`` inputs into its first input directory if absent:
    specs (plus ``videos`` rendered videos in ``videos/``), or (``render``) videos only, with
    sidecars and a ground-truth dataset."""
    from hahoi_batch.synth.video import GROUND_TRUTH_DIR, render_corpus

    gen = job.corpus.generate
    target = Path(job.corpus.inputs[0].removeprefix("file://"))
    if gen.render:
        if (target / GROUND_TRUTH_DIR / "dataset.json").exists():
            return []  # rendered by an earlier run
        size = tuple(int(v) for v in gen.size.split("x"))
        return [r.video for r in render_corpus(target, demo_specs(gen.sequences, gen.frames, gen.fps, gen.seed),
                                               size, gen.camera, gen.seed, log=log)]
    written = []
    videos = target / "videos"
    if gen.videos and not (videos / GROUND_TRUTH_DIR / "dataset.json").exists():
        # rendered videos beside the specs: they take the video path (human and object stages)
        size = tuple(int(v) for v in gen.size.split("x"))
        written += [r.video for r in render_corpus(videos, demo_specs(gen.videos, gen.frames, gen.fps, gen.seed + 1000),
                                                   size, gen.camera, gen.seed, log=log)]
    for spec in demo_specs(gen.sequences, gen.frames, gen.fps, gen.seed):
        path = target / f"{spec['motion']}-{spec['object']}-{spec['seed']:04d}.synth.json"
        if not path.exists():
            atomic.write_text(path, json.dumps(spec, indent=1) + "\n")
            written.append(path)
    return written
