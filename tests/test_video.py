import numpy as np
import pytest

from hahoi_batch.video import InputError, iter_frames, probe

from pathlib import Path

SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "samples"


def _write_video(path, frames=12, size=(64, 48), fps=30, rotate=None):
    import av

    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        s.width, s.height, s.pix_fmt = size[0], size[1], "yuv420p"
        if rotate is not None:
            s.metadata["rotate"] = str(rotate)
        for i in range(frames):
            img = np.zeros((size[1], size[0], 3), np.uint8)
            img[:, : (i * 4) % size[0]] = 200
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def test_probe_generated(tmp_path):
    p = tmp_path / "v.mp4"
    _write_video(p, fps=30)
    info = probe(p)
    assert (info.width, info.height, info.frame_count) == (64, 48, 12)
    assert info.fps == pytest.approx(30) and not info.variable_rate
    assert info.times[0] == 0 and info.times[-1] == pytest.approx(11 / 30, abs=1e-3)
    frames = list(iter_frames(p))
    assert len(frames) == 12 and frames[0][2].shape == (48, 64, 3)


def test_odd_rate(tmp_path):
    from fractions import Fraction

    p = tmp_path / "v.mp4"
    _write_video(p, fps=Fraction(30000, 1001))
    assert probe(p).fps == pytest.approx(29.97, abs=0.01)


@pytest.mark.parametrize(
    "content,message",
    [
        (b"", "empty file"),
        (b"this is text, not a video\n" * 10, "not a readable video file"),
    ],
)
def test_bad_files(tmp_path, content, message):
    p = tmp_path / "bad.mp4"
    p.write_bytes(content)
    with pytest.raises(InputError, match=message):
        probe(p)


def test_truncated(tmp_path):
    p = tmp_path / "v.mp4"
    _write_video(p, frames=60, size=(160, 120))
    data = p.read_bytes()
    (tmp_path / "t.mp4").write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError, match="t.mp4"):
        probe(tmp_path / "t.mp4")


def test_no_video_stream(tmp_path):
    import av

    p = tmp_path / "a.m4a"
    with av.open(str(p), "w") as c:
        s = c.add_stream("aac", rate=16000)
        frame = av.AudioFrame.from_ndarray(
            np.zeros((1, 1024), np.float32), format="fltp", layout="mono"
        )
        frame.sample_rate = 16000
        for pkt in s.encode(frame):
            c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    with pytest.raises(InputError, match="no video stream"):
        probe(p)


@pytest.mark.skipif(not SAMPLES.is_dir(), reason="../shared/samples not present")
def test_real_samples():
    info = probe(SAMPLES / "table_lift.mp4")
    assert info.frame_count > 100 and info.fps == pytest.approx(30)


def _write_counter_video(path, frames, size=(64, 48), fps=30, gop=None):
    """Frame i has grey level (i * 7) % 200 + 20 everywhere, written by VideoWriter (libx264)."""
    from hahoi_batch.video import VideoWriter

    w = VideoWriter(path, size[0], size[1], fps, crf=0)
    if gop is not None:
        w._stream.codec_context.gop_size = gop
    for i in range(frames):
        w.write(np.full((size[1], size[0], 3), (i * 7) % 200 + 20, np.uint8))
    w.close()


def _level(i):
    return (i * 7) % 200 + 20


def test_video_writer_round_trip(tmp_path):
    from hahoi_batch.video import VideoWriter

    p = tmp_path / "w.mp4"
    _write_counter_video(p, 15)
    info = probe(p)
    assert (info.width, info.height, info.frame_count) == (64, 48, 15) and info.fps == pytest.approx(30)
    with pytest.raises(ValueError, match="even"):
        VideoWriter(tmp_path / "odd.mp4", 63, 48, 30)


def test_frames_at_picks_the_wanted_frames_scaled_and_seeks_over_gaps(tmp_path):
    from hahoi_batch.video import frames_at

    p = tmp_path / "long.mp4"
    fps, n = 30, 900  # 30 s with a keyframe every 2 s: the 5 s gaps below are seeked over
    _write_counter_video(p, n, fps=fps, gop=60)
    wanted = [0, 1, 200, 201, 500, 899]
    got = list(frames_at(p, [i / fps for i in wanted], size=(32, 24)))
    assert [k for k, _ in got] == list(range(len(wanted)))
    for (k, img), i in zip(got, wanted):
        assert img.shape == (24, 32, 3) and abs(int(np.median(img)) - _level(i)) <= 2, (i, np.median(img))
    # times past the end get nothing; full size when no size is given
    tail = list(frames_at(p, [899 / fps, 1000.0]))
    assert len(tail) == 1 and tail[0][1].shape == (48, 64, 3)
    with pytest.raises(ValueError, match="non-decreasing"):
        list(frames_at(p, [1.0, 0.5]))
    with pytest.raises(InputError, match="file not found"):
        list(frames_at(tmp_path / "missing.mp4", [0.0]))


def test_frames_at_rotated_video(tmp_path):
    from hahoi_batch.video import frames_at

    p = tmp_path / "r.mp4"
    _write_video(p, frames=6, size=(64, 48), rotate=90)
    rot = probe(p).rotation
    (k, img), = frames_at(p, [0.0], size=(24, 32) if rot in (90, 270) else (32, 24))
    assert k == 0 and img.shape == ((32, 24, 3) if rot in (90, 270) else (24, 32, 3))


def _ffmpeg(*args):
    import shutil
    import subprocess

    exe = shutil.which("ffmpeg")
    if exe is None:
        pytest.fail("ffmpeg is not installed (tools/test.sh installs Debian's ffmpeg)")
    subprocess.run([exe, "-loglevel", "error", "-y", *map(str, args)], check=True, timeout=120)


@pytest.fixture(scope="module")
def ten_seconds(tmp_path_factory):
    """10 s of 30 fps H.264 with a keyframe every 2 s, moov at the end and (faststart) at the front."""
    d = tmp_path_factory.mktemp("ffmpeg")
    src = ["-f", "lavfi", "-i", "testsrc=size=160x120:rate=30", "-t", "10", "-c:v", "libx264", "-g", "60", "-pix_fmt", "yuv420p"]
    _ffmpeg(*src, d / "end.mp4")
    _ffmpeg(*src, "-movflags", "+faststart", d / "front.mp4")
    return d


def test_a_stream_copy_cut_with_an_edit_list_is_not_truncated(ten_seconds, tmp_path):
    """``-ss`` off a keyframe with ``-c copy`` keeps the samples from the keyframe before, hidden by
    an edit list: the container counts 161 samples, the decoder presents the 4 s asked for."""
    import av

    cut = tmp_path / "cut.mp4"
    _ffmpeg("-ss", 3.3, "-i", ten_seconds / "end.mp4", "-c", "copy", "-t", 4, cut)
    with av.open(str(cut)) as c:
        assert c.streams.video[0].frames > 150  # the hidden samples are in the container's count
    info = probe(cut)
    assert info.fps == pytest.approx(30) and abs(info.frame_count - 122) <= 2
    assert info.times[0] == 0.0 and info.times[-1] == pytest.approx((info.frame_count - 1) / 30, abs=1e-3)


def test_truncation_is_found_from_the_presented_duration(ten_seconds, tmp_path):
    front = (ten_seconds / "front.mp4").read_bytes()
    (tmp_path / "front_cut.mp4").write_bytes(front[: int(len(front) * 0.7)])  # moov first: the header says 10 s
    with pytest.raises(InputError, match=r"front_cut.mp4: truncated: frames end at [0-9.]+ s of the 10.00 s"):
        probe(tmp_path / "front_cut.mp4")
    end = (ten_seconds / "end.mp4").read_bytes()
    (tmp_path / "end_cut.mp4").write_bytes(end[: int(len(end) * 0.7)])  # moov at the end: lost with the tail
    with pytest.raises(InputError, match="end_cut.mp4: not a readable video file"):
        probe(tmp_path / "end_cut.mp4")
    assert probe(ten_seconds / "front.mp4").frame_count == 300 == probe(ten_seconds / "end.mp4").frame_count


SRC_2S = ["-f", "lavfi", "-i", "testsrc=size=160x120:rate=30", "-t", "2", "-pix_fmt", "yuv420p"]
CONTAINER_CASES = {
    # name: (output file, encoder arguments, expected (width, height)[, expected frames, default 60])
    "mp4-moov-at-end": ("a.mp4", ["-c:v", "libx264"], (160, 120)),
    "mp4-faststart": ("a.mp4", ["-c:v", "libx264", "-movflags", "+faststart"], (160, 120)),
    "mp4-bframes": ("a.mp4", ["-c:v", "libx264", "-bf", "3", "-b_strategy", "0"], (160, 120)),
    "mp4-fragmented": ("a.mp4", ["-c:v", "libx264", "-movflags", "frag_keyframe+empty_moov"], (160, 120)),
    "mp4-rotated-90": ("a.mp4", ["-c:v", "libx264"], (120, 160)),  # rotation tag added by a stream copy below
    "mkv-h264": ("a.mkv", ["-c:v", "libx264"], (160, 120)),
    "webm-vp9": ("a.webm", ["-c:v", "libvpx-vp9", "-deadline", "realtime", "-cpu-used", "8"], (160, 120)),
    "mov-h264": ("a.mov", ["-c:v", "libx264"], (160, 120)),
    "avi-mpeg4": ("a.avi", ["-c:v", "mpeg4"], (160, 120)),
    "mov-hevc": ("a.mov", ["-c:v", "libx265", "-tag:v", "hvc1", "-x265-params", "log-level=error"], (160, 120)),  # phones
    # frames shifted before 0 are hidden by the edit list: the decoder presents the last 1.5 s
    "mp4-negative-start": ("a.mp4", ["-c:v", "libx264", "-output_ts_offset", "-0.5"], (160, 120), 45),
    "mkv-offset-start": ("a.mkv", ["-c:v", "libx264", "-output_ts_offset", "3.0"], (160, 120)),
}


@pytest.mark.parametrize("case", sorted(CONTAINER_CASES))
def test_containers_and_codecs_give_every_frame_with_its_time(case, tmp_path):
    name, enc, size, *frames = CONTAINER_CASES[case]
    frames = frames[0] if frames else 60
    path = tmp_path / name
    _ffmpeg(*SRC_2S, *enc, path)
    if case == "mp4-rotated-90":  # ffmpeg 5 writes the display matrix from the tag only when copying
        _ffmpeg("-i", path, "-c", "copy", "-metadata:s:v:0", "rotate=90", path := tmp_path / "rotated.mp4")
    info = probe(path)
    t = np.asarray(info.times)
    assert (info.width, info.height) == size and info.frame_count == frames, (case, info.frame_count)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and t[-1] == pytest.approx((frames - 1) / 30, abs=2e-3)
    assert info.fps == pytest.approx(30, rel=1e-3) and not info.variable_rate


def test_variable_frame_rate_keeps_its_timestamps(tmp_path):
    """30 frames at 30 fps, then 30 at 15 fps: the times are the presented ones, not i / fps."""
    path = tmp_path / "vfr.mp4"
    _ffmpeg("-f", "lavfi", "-i", "testsrc=size=160x120:rate=30", "-frames:v", "60", "-pix_fmt", "yuv420p",
            "-vf", "setpts='if(lt(N,30),N,30+(N-30)*2)/30/TB'", "-fps_mode", "vfr", "-c:v", "libx264", path)
    info = probe(path)
    t = np.asarray(info.times)
    assert info.frame_count == 60 and info.variable_rate
    assert t[29] == pytest.approx(29 / 30, abs=2e-3) and t[-1] == pytest.approx((30 + 29 * 2) / 30, abs=2e-3)
