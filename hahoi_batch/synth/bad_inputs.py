"""A generated corpus of awkward and broken inputs, each with the outcome a conversion must give.

One short rendered video (a person lifting a box, with its sidecar) is turned by Debian's
``ffmpeg`` into the cases: containers and codecs, frame sizes from 16 px to 8K, frame rates from
1 to 240 fps, truncation and corruption, no person / two people / an object never visible, one
frame and long clips, names with unicode and spaces, symlinks, unreadable files, and malformed
sidecars. ``cases.json`` lists them; ``corpus/`` holds the inputs::

    cases = write_bad_inputs(Path("out/bad"))      # -> out/bad/corpus/..., out/bad/cases.json
    hahoi-batch convert jobs/bad_inputs.yaml       # converts the good ones, records the rest

A case's ``expect`` is ``ok`` (it converts) or ``fail``; ``reason`` is a fragment of the failure
message a user must see (the job records it per sequence in ``job_report.json``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CASES_JSON = "cases.json"
CORPUS_DIR = "corpus"
BASE_SPEC = {"seed": 3, "motion": "lift", "object": "box", "frames": 16, "fps": 30.0}
BASE_SIZE = (320, 240)


class GeneratorError(RuntimeError):
    """The corpus cannot be generated here (no ffmpeg, or ffmpeg failed)."""


@dataclass(frozen=True)
class Case:
    """One input of the corpus.

    name: file name under ``corpus/`` (unicode and spaces included); group: container, size,
    rate, damage, content, length, name or sidecar; expect: ``ok`` or ``fail``; reason: for
    ``fail``, a fragment of the recorded failure message; note: what the case is.
    """

    name: str
    group: str
    expect: str
    reason: str = ""
    note: str = ""

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def _ffmpeg() -> str:
    exe = shutil.which("ffmpeg")
    if exe is None:
        raise GeneratorError("ffmpeg is not installed (Debian: apt-get install ffmpeg; tools/test.sh installs it)")
    return exe


def _run(*args) -> None:
    cmd = [_ffmpeg(), "-loglevel", "error", "-y", *map(str, args)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise GeneratorError(f"ffmpeg failed ({' '.join(cmd[3:])}): {r.stderr.strip()[-500:]}")


def _has_encoder(name: str) -> bool:
    r = subprocess.run([_ffmpeg(), "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=60)
    return any(line.split()[1:2] == [name] for line in r.stdout.splitlines() if line.startswith(" "))


def _sidecar(base: dict, scale: tuple[float, float] | None = (1.0, 1.0), **changes) -> dict:
    """The base sidecar without its sequence id (ids come from file names), with the intrinsics
    scaled for a resized video (dropped when ``scale`` is None) and ``changes`` applied."""
    doc = {k: v for k, v in base.items() if k not in ("sequence_id", "notes")}
    if scale is None:
        doc.pop("intrinsics", None)
    elif scale != (1.0, 1.0):
        sx, sy = scale
        k = doc["intrinsics"]
        doc["intrinsics"] = {"fx": k["fx"] * sx, "fy": k["fy"] * sy, "cx": k["cx"] * sx, "cy": k["cy"] * sy}
    if "prompt" in doc and scale not in (None, (1.0, 1.0)):
        sx, sy = scale
        box = doc["prompt"]["box"]
        doc["prompt"] = {**doc["prompt"], "box": [round(box[0] * sx), round(box[1] * sy), round(box[2] * sx), round(box[3] * sy)]}
    doc.update(changes)
    return doc


def write_bad_inputs(out: str | Path, log=None) -> list[Case]:
    """Write the corpus into ``out/corpus`` and the case list into ``out/cases.json``; returns the
    cases. Idempotent: an ``out`` that holds ``cases.json`` is read back, not rewritten."""
    out = Path(out)
    if (out / CASES_JSON).is_file():
        return [Case(**c) for c in json.loads((out / CASES_JSON).read_text())]
    from hahoi_batch import atomic
    from hahoi_batch.bodies import load_body
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.video import load_masks, render_sequence

    corpus = out / CORPUS_DIR
    work = out / "build"
    corpus.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    body = load_body("anny")
    W, H = BASE_SIZE
    seq = generate(SynthSpec.from_dict({**BASE_SPEC, "width": W, "height": H}), body)
    r = render_sequence(seq, body, work, size=BASE_SIZE, ground_truth=False)
    base, base_side = r.video, json.loads(r.sidecar.read_text())
    shutil.copyfile(r.template, corpus / "object.ply")
    # an edit-list source: the same frames with a keyframe every 6, so a copy-cut lands mid-GOP
    gop = work / "gop6.mp4"
    _run("-i", base, "-c:v", "libx264", "-g", "6", "-bf", "2", "-pix_fmt", "yuv420p", gop)

    cases: list[Case] = []

    def add(name, group, expect, reason="", note="", sidecar: dict | str | bytes | None = None):
        if sidecar is not None:
            path = corpus / f"{name}.json"
            if isinstance(sidecar, dict):
                sidecar = json.dumps(sidecar, indent=1)
            atomic.write_bytes(path, sidecar if isinstance(sidecar, bytes) else sidecar.encode())
        cases.append(Case(name, group, expect, reason, note))
        if log:
            log(f"[{len(cases)}] {group}: {name} (expect {expect})")

    def make(name, *args, group, expect="ok", reason="", note="", sidecar=None, src=base):
        _run("-i", src, *args, corpus / name)
        add(name, group, expect, reason, note, sidecar)

    side = _sidecar(base_side)
    x264 = ("-c:v", "libx264", "-pix_fmt", "yuv420p")

    # --- containers and codecs: each converts with the right frames and times ---------------------
    shutil.copyfile(base, corpus / "plain.mp4")
    add("plain.mp4", "container", "ok", note="H.264 MP4 as rendered", sidecar=side)
    make("faststart.mp4", "-c", "copy", "-movflags", "+faststart", group="container", note="moov before mdat", sidecar=side)
    make("moov-at-end.mp4", "-c", "copy", group="container", note="moov after mdat (ffmpeg's default)", sidecar=side)
    make("fragmented.mp4", "-c", "copy", "-movflags", "frag_keyframe+empty_moov", group="container", note="fragmented MP4 (fMP4)", sidecar=side)
    make("b-frames.mp4", *x264, "-bf", "3", group="container", note="B-frames: a negative composition offset at the start", sidecar=side)
    make("edit-list-cut.mp4", "-ss", "0.2", "-c", "copy", src=gop, group="container",
         note="-ss with -c copy: an edit list hides the samples before the cut", sidecar=side)
    make("rotated-phone.mp4", "-vf", "transpose=1", *x264, group="container",
         note="stored sideways with a 90 degree display matrix, as phones write it", sidecar=side)
    # rotate=270: displayed turned 270 degrees clockwise, which undoes transpose=1 (90 clockwise)
    _run("-i", corpus / "rotated-phone.mp4", "-c", "copy", "-metadata:s:v:0", "rotate=270", work / "rot.mp4")
    os.replace(work / "rot.mp4", corpus / "rotated-phone.mp4")
    make("variable-rate.mp4", "-vf", "setpts='if(lt(N,8),N/30,8/30+(N-8)/15)/TB'", "-fps_mode", "vfr", *x264,
         group="container", note="variable frame rate: 8 frames at 30 fps, then 15 fps", sidecar=side)
    make("shifted-start.mkv", "-c", "copy", "-output_ts_offset", "3", group="container", note="Matroska whose first frame is at 3 s", sidecar=side)
    make("matroska.mkv", *x264, group="container", note="H.264 in Matroska", sidecar=side)
    make("webm-vp9.webm", "-c:v", "libvpx-vp9", "-deadline", "realtime", "-cpu-used", "8", "-b:v", "1M", group="container", note="VP9 in WebM", sidecar=side)
    make("quicktime.mov", *x264, group="container", note="H.264 in QuickTime", sidecar=side)
    make("mpeg4.avi", "-c:v", "mpeg4", "-q:v", "3", group="container", note="MPEG-4 part 2 in AVI", sidecar=side)
    make("mjpeg.avi", "-c:v", "mjpeg", "-q:v", "3", group="container", note="Motion JPEG in AVI", sidecar=side)
    make("upper-case.MP4", "-c", "copy", group="container", note="upper-case extension", sidecar=side)
    if _has_encoder("libx265"):
        make("hevc-phone.mov", "-c:v", "libx265", "-tag:v", "hvc1", "-x265-params", "log-level=error", "-pix_fmt", "yuv420p",
             group="container", note="HEVC in QuickTime (hvc1), as phones write it", sidecar=side)

    # --- frame sizes ----------------------------------------------------------------------------------
    def resized(name, w, h, expect, reason="", note="", pad=False):
        vf = f"scale={w}:{h}" if not pad else f"crop={w}:{h}"
        make(name, "-vf", vf, *x264, group="size", expect=expect, reason=reason, note=note,
             sidecar=_sidecar(base_side, None if pad else (w / W, h / H)))

    resized("tiny-16px.mp4", 16, 16, "fail", "too small", note="16x16 px")
    resized("small-64px.mp4", 64, 48, "fail", "too small", note="64x48 px: below ingest.min_side")
    resized("portrait-crop.mp4", 160, 240, "ok", note="vertical 160x240 (cropped, no intrinsics in the sidecar)", pad=True)
    resized("full-hd.mp4", 1920, 1440, "ok", note="1920x1440")
    make("uhd-4k.mp4", "-vf", "scale=3840:2160", *x264, "-preset", "ultrafast", group="size", note="3840x2160 (4K UHD)",
         sidecar=_sidecar(base_side, (3840 / W, 2160 / H)))
    make("over-8k.mp4", "-vf", "scale=8192:4608", "-frames:v", "3", *x264, "-preset", "ultrafast", group="size", expect="fail",
         reason="exceeds max_pixels", note="8192x4608: above ingest.max_pixels", sidecar=_sidecar(base_side, (8192 / W, 4608 / H)))

    # --- frame rates: the same frames presented at another rate ------------------------------------------
    for fps in (1, 5, 24, 29.97, 60, 120, 240):
        tag = str(fps).replace(".", "_")
        make(f"rate-{tag}fps.mp4", "-vf", f"setpts=N/({fps}*TB)", "-r", str(fps), *x264, group="rate", note=f"{fps} fps", sidecar=side)

    # --- damage: truncation and corruption -------------------------------------------------------------
    fast = corpus / "faststart.mp4"
    data = fast.read_bytes()
    for pct in (10, 50, 90):
        name = f"truncated-{pct}pct.mp4"
        atomic.write_bytes(corpus / name, data[: len(data) * pct // 100])
        # the first keyframe is a large share of a short clip: cut before its end nothing decodes
        add(name, "damage", "fail", "truncated" if pct >= 90 else "cannot decode", note=f"faststart MP4 cut at {pct}% of its bytes", sidecar=side)
    tail_moov = (corpus / "moov-at-end.mp4").read_bytes()
    atomic.write_bytes(corpus / "truncated-no-moov.mp4", tail_moov[: len(tail_moov) * 9 // 10])
    add("truncated-no-moov.mp4", "damage", "fail", "not a readable video", note="moov at the end, cut at 90%: no index", sidecar=side)
    rng = np.random.default_rng(0)
    head = bytearray(data)
    head[8:72] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
    atomic.write_bytes(corpus / "corrupt-header.mp4", bytes(head))
    add("corrupt-header.mp4", "damage", "fail", "not a readable video", note="64 random bytes over the ftyp/moov header", sidecar=side)
    mid = bytearray(data)
    at = len(mid) // 2
    mid[at:at + 4096] = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    atomic.write_bytes(corpus / "corrupt-middle.mp4", bytes(mid))
    add("corrupt-middle.mp4", "damage", "fail", "decode", note="4 KiB of random bytes in the middle of the frame data", sidecar=side)
    atomic.write_bytes(corpus / "zero-bytes.mp4", b"")
    add("zero-bytes.mp4", "damage", "fail", "empty file", note="0 bytes")
    atomic.write_text(corpus / "text-file.mp4", "this is not a video\n")
    add("text-file.mp4", "damage", "fail", "not a readable video", note="a text file named .mp4")
    audio = corpus / "audio-only.mp4"
    _run("-f", "lavfi", "-i", "sine=frequency=440:duration=1", "-c:a", "aac", audio)
    add("audio-only.mp4", "damage", "fail", "no video stream", note="an MP4 with an audio track only")

    # --- content: people and objects ---------------------------------------------------------------------
    _run("-f", "lavfi", "-i", f"testsrc2=size={W}x{H}:rate=30:duration=0.8", *x264, corpus / "no-person.mp4")
    add("no-person.mp4", "content", "fail", "a person was found in 0 of", note="a test pattern: nobody in it")
    _run("-f", "lavfi", "-i", f"color=c=gray:size={W}x{H}:rate=30:duration=0.8", *x264, corpus / "empty-gray.mp4")
    add("empty-gray.mp4", "content", "fail", "a person was found in 0 of", note="a flat gray video")
    _run("-i", base, "-i", base, "-filter_complex", "hstack=inputs=2", *x264, corpus / "two-people.mp4")
    add("two-people.mp4", "content", "ok", note="the clip twice side by side (640x240): two people, each with a box; one is converted",
        sidecar=_sidecar(base_side, None))
    _hide_object(base, load_masks(r.masks)["object"], corpus / "object-never-visible.mp4")
    add("object-never-visible.mp4", "content", "fail", "prompt", note="the box painted out of every frame, no prompt",
        sidecar={k: v for k, v in side.items() if k != "prompt"})
    shutil.copyfile(base, corpus / "no-sidecar.mp4")
    add("no-sidecar.mp4", "content", "fail", "prompt",
        note=f"no sidecar: no intrinsics, template or prompt; the box is not found from the hands in {BASE_SPEC['frames']} frames, and the message says which prompt to give")

    # --- length ----------------------------------------------------------------------------------------
    make("one-frame.mp4", "-frames:v", "1", *x264, group="length", expect="fail", reason="min_frames", note="a single frame", sidecar=side)
    _run("-stream_loop", "7", "-i", base, *x264, corpus / "long-loop.mp4")
    add("long-loop.mp4", "length", "ok", note=f"{8 * BASE_SPEC['frames']} frames: the clip looped 8 times", sidecar=side)
    _run("-stream_loop", "49", "-i", base, "-vf", "scale=64:48", *x264, corpus / "too-long.mp4")
    add("too-long.mp4", "length", "fail", "more than max_frames", note=f"{50 * BASE_SPEC['frames']} frames: above the job's ingest.max_frames")

    # --- names and file kinds ----------------------------------------------------------------------------
    for name, note in (("café ünïcödé.mp4", "unicode in the name"), ("name with  spaces.mp4", "spaces in the name"),
                       ("日本語の動画.mp4", "CJK name")):
        shutil.copyfile(base, corpus / name)
        add(name, "name", "ok", note=note, sidecar=side)
    (corpus / "symlink.mp4").symlink_to("plain.mp4")
    add("symlink.mp4", "name", "ok", note="a symlink to plain.mp4 (converted as its own sequence)", sidecar=side)
    (corpus / "dangling-link.mp4").symlink_to("does-not-exist.mp4")
    add("dangling-link.mp4", "name", "fail", "not found", note="a symlink to nothing")
    shutil.copyfile(base, corpus / "unreadable.mp4")
    os.chmod(corpus / "unreadable.mp4", 0)
    readable = os.access(corpus / "unreadable.mp4", os.R_OK)  # root reads a mode-000 file
    add("unreadable.mp4", "name", "ok" if readable else "fail", "" if readable else "cannot read",
        note="mode 000" + (" (readable here: run as root)" if readable else ""), sidecar=side)

    # --- malformed sidecars (on good videos) -------------------------------------------------------------
    bad_sidecars = {
        "sidecar-not-json": (b"{not json", "not valid JSON"),
        "sidecar-binary": (bytes(range(256)), "sidecar"),
        "sidecar-empty": (b"", "sidecar"),
        "sidecar-array": (b"[1, 2, 3]", "sidecar"),
        "sidecar-wrong-types": ({**side, "intrinsics": "fast"}, "intrinsics"),
        "sidecar-unknown-key": ({**side, "colour": "red"}, "colour"),
        "sidecar-negative-focal": ({**side, "intrinsics": {**side["intrinsics"], "fx": -100.0}}, "fx"),
        "sidecar-missing-template": ({**side, "object": {**side["object"], "template": "missing.ply"}}, "no such file"),
        "sidecar-template-escapes": ({**side, "object": {**side["object"], "template": "../../../../../nothing/here.ply"}}, "no such file"),
        "sidecar-template-not-a-mesh": ({**side, "object": {**side["object"], "template": "sidecar-template-not-a-mesh.mp4.json"}}, "object.template"),
        "sidecar-box-outside": ({**side, "prompt": {"frame": 0, "box": [900, 900, 1000, 1000]}}, "outside the 320x240 image"),
        "sidecar-prompt-frame-past-end": ({**side, "prompt": {**side["prompt"], "frame": 10_000}}, "beyond the clip"),
    }
    for stem, (doc, reason) in bad_sidecars.items():
        shutil.copyfile(base, corpus / f"{stem}.mp4")
        add(f"{stem}.mp4", "sidecar", "fail", reason, note=f"sidecar: {stem.removeprefix('sidecar-').replace('-', ' ')}", sidecar=doc)

    shutil.rmtree(work, ignore_errors=True)
    atomic.write_text(out / CASES_JSON, json.dumps([c.to_json() for c in cases], indent=1, ensure_ascii=False) + "\n")
    return cases


def _hide_object(video: Path, object_masks: np.ndarray, out: Path) -> None:
    """Re-encode ``video`` with the object's pixels (``object_masks`` (T, H, W) bool, dilated)
    inpainted from their surroundings, so the object is never visible."""
    import cv2

    from hahoi_batch.video import VideoWriter, probe, iter_frames

    info = probe(video)
    writer = VideoWriter(out, info.width, info.height, info.fps)
    try:
        kernel = np.ones((7, 7), np.uint8)
        for t, _, frame in iter_frames(video):
            mask = cv2.dilate(object_masks[t].astype(np.uint8), kernel)
            writer.write(cv2.inpaint(np.ascontiguousarray(frame), mask, 5, cv2.INPAINT_TELEA))
        writer.close()
    except BaseException:
        writer.abort()
        raise


def main(argv: list[str] | None = None) -> int:
    """``python -m hahoi_batch.synth.bad_inputs OUT``: write the corpus and print its cases."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m hahoi_batch.synth.bad_inputs", description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="directory to write corpus/ and cases.json into")
    args = ap.parse_args(argv)
    try:
        cases = write_bad_inputs(args.out, log=lambda m: print(m, file=sys.stderr))
    except GeneratorError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"{len(cases)} cases in {Path(args.out) / CORPUS_DIR} ({sum(c.expect == 'ok' for c in cases)} should convert); "
          f"list: {Path(args.out) / CASES_JSON}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
