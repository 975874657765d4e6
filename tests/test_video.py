"""Video reading: single streams, truncated files, stereo pairing with an offset."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from hawkeye import video
from hawkeye.errors import InputError
from hawkeye.video import StereoReader, VideoWriter, decode_only_rate, open_video

W, H, FPS = 160, 96, 30.0


def frame_with_number(i: int) -> np.ndarray:
    """A frame whose mean grey level encodes its index (robust to MJPEG compression)."""
    return np.full((H, W, 3), 20 + 3 * i, np.uint8)


def decoded_index(frame: np.ndarray) -> int:
    return int(round((float(frame.mean()) - 20) / 3))


def write_video(path: Path, n: int, fps: float = FPS, size: tuple[int, int] = (W, H),
                first: int = 0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for i in range(first, first + n):
        writer.write(cv2.resize(frame_with_number(i), size))
    writer.release()
    return path


def test_stream_reads_every_frame(tmp_path):
    path = write_video(tmp_path / "a.avi", 40)
    stream = open_video(path)
    assert stream.size == (W, H)
    assert stream.fps == pytest.approx(FPS)
    assert stream.frame_count == 40
    indices = [(i, decoded_index(f)) for i, f in stream]
    assert indices == [(i, i) for i in range(40)]
    assert stream.frames_read == 40
    assert not stream.stopped_early and stream.stopped_at is None


def test_missing_and_non_video_files_name_the_file(tmp_path):
    with pytest.raises(InputError, match="not found") as e:
        open_video(tmp_path / "nope.mp4")
    assert e.value.path == tmp_path / "nope.mp4"
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(InputError) as e:
        open_video(junk)
    assert e.value.path == junk
    empty = tmp_path / "empty.avi"
    empty.write_bytes(b"")
    with pytest.raises(InputError):
        open_video(empty)


def test_truncated_video_is_read_as_far_as_possible(tmp_path):
    path = write_video(tmp_path / "t.avi", 60)
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    stream = open_video(cut)
    assert stream.frame_count == 60  # the header still claims the full length
    frames = [i for i, _ in stream]
    assert 10 < len(frames) < 60
    assert frames == list(range(len(frames)))
    assert stream.stopped_early and stream.stopped_at == len(frames)


@pytest.mark.parametrize("offset", [0, 3, -2])
def test_stereo_pairs_frames_with_offset(tmp_path, offset):
    left = write_video(tmp_path / "l.avi", 30)
    right = write_video(tmp_path / "r.avi", 30)
    with StereoReader(left, right, offset) as reader:
        assert reader.frame_count == 30 - abs(offset)
        triples = [(i, decoded_index(a), decoded_index(b)) for i, a, b in reader]
    first = max(-offset, 0)
    assert [t[0] for t in triples] == list(range(first, first + 30 - abs(offset)))
    for i, a, b in triples:
        assert a == i and b == i + offset
    assert reader.stopped_early_at is None


def test_stereo_stops_at_the_shorter_and_reports_a_truncated_stream(tmp_path):
    left = write_video(tmp_path / "l.avi", 60)
    right = write_video(tmp_path / "r.avi", 60)
    data = right.read_bytes()
    right.write_bytes(data[: len(data) // 2])
    reader = StereoReader(left, right)
    n = sum(1 for _ in reader)
    assert 10 < n < 60
    assert reader.stopped_early_at == n


def test_stereo_checks_fps_and_offset_and_pairs_two_frame_sizes(tmp_path):
    left = write_video(tmp_path / "l.avi", 20)
    small = write_video(tmp_path / "s.avi", 20, size=(W // 2, H // 2))
    slow = write_video(tmp_path / "f.avi", 20, fps=25.0)
    with StereoReader(left, small) as reader:  # two different cameras: each its own size
        assert reader.sizes == {"left": (W, H), "right": (W // 2, H // 2)}
        shapes = {(a.shape, b.shape) for _, a, b in reader}
    assert shapes == {((H, W, 3), (H // 2, W // 2, 3))}
    with pytest.raises(InputError, match="frame rate") as e:
        StereoReader(left, slow)
    assert e.value.path == slow
    right = write_video(tmp_path / "r.avi", 20)
    with pytest.raises(InputError, match="longer than"):
        StereoReader(left, right, 25)


def test_early_break_and_transform_and_decode_rate(tmp_path):
    left = write_video(tmp_path / "l.avi", 50)
    right = write_video(tmp_path / "r.avi", 50)
    to_gray = lambda f: cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)  # noqa: E731
    with StereoReader(left, right, transform=to_gray) as reader:
        for i, a, b in reader:
            assert a.ndim == 2 and b.shape == (H, W)
            if i == 5:
                break
    assert reader.stopped_early_at is None
    assert decode_only_rate(left, right, max_frames=20) > 0


@pytest.mark.parametrize("offset", [0, 3, -2])
def test_stereo_start_frame_keeps_video_frame_numbers(tmp_path, offset):
    left = write_video(tmp_path / "l.avi", 30)
    right = write_video(tmp_path / "r.avi", 30)
    start = 7
    with StereoReader(left, right, offset, start_frame=start) as reader:
        assert reader.frame_count == 30 - start - max(offset, 0)
        triples = [(i, decoded_index(a), decoded_index(b)) for i, a, b in reader]
    assert [t[0] for t in triples] == list(range(start, start + reader.frame_count))
    for i, a, b in triples:
        assert a == i and b == i + offset
    assert reader.stopped_early_at is None
    with pytest.raises(InputError, match="past the end"):
        StereoReader(left, right, offset, start_frame=30)
    stream = open_video(left)
    assert [i for i, _ in stream.frames(25)] == [25, 26, 27, 28, 29]


@pytest.mark.parametrize("suffix, fourcc", [(".avi", "MJPG"), (".mp4", "mp4v")])
def test_grey_frames_are_the_luma_of_the_bgr_frames(tmp_path, suffix, fourcc):
    """grey_frames: OpenCV's grey exactly by default; with PyAV (the decoder's own luma
    plane) the frames OpenCV gives, as
    grey, frame for frame: same count and indices, grey levels within compression rounding,
    reduced by area averaging; from a start frame too, and truncation is recorded."""
    path = tmp_path / f"g{suffix}"  # MJPG is full-range YUV, MPEG-4 video range
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (W, H))
    rng = np.random.default_rng(0)
    for i in range(30):  # coloured noise: luma of colour, not just of grey
        writer.write(rng.integers(0, 256, (H, W, 3), dtype=np.uint8) // 2 + 3 * i)
    writer.release()
    bgr = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for _, f in open_video(path)]
    grey = list(open_video(path).grey_frames(decoder="pyav"))
    by_opencv = list(open_video(path).grey_frames(decoder="opencv"))
    assert all(np.array_equal(g, b) for (_, g), b in zip(by_opencv, bgr, strict=True))
    assert [i for i, _ in grey] == list(range(30))
    for (_, g), b in zip(grey, bgr, strict=True):
        assert g.shape == b.shape and g.dtype == np.uint8
        assert np.abs(g.astype(int) - b).mean() < 2.0
    later = list(open_video(path).grey_frames(start=10, downscale=2, decoder="pyav"))
    assert [i for i, _ in later] == list(range(10, 30))
    half = cv2.resize(bgr[10], (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    assert later[0][1].shape == (H // 2, W // 2)
    assert np.abs(later[0][1].astype(int) - half).mean() < 2.0
    if suffix == ".avi":  # (an MP4 cut in half loses its index at the end: it won't open)
        cut = tmp_path / f"cut{suffix}"
        cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        stream = open_video(cut)
        frames = [i for i, _ in stream.grey_frames(decoder="pyav")]
        assert 5 < len(frames) < 30 and stream.stopped_early
        assert stream.stopped_at == len(frames)


def test_one_decoding_thread_gives_the_same_frames(tmp_path):
    """open_video(path, decode_threads=1) (the camera workers' setting) decodes exactly the
    frames FFmpeg's own thread choice does."""
    path = tmp_path / "t.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
    rng = np.random.default_rng(3)
    for i in range(40):
        writer.write(rng.integers(0, 256, (H, W, 3), dtype=np.uint8) // 2 + 2 * i)
    writer.release()
    default = [f for _, f in open_video(path)]
    single = [f for _, f in open_video(path, decode_threads=1)]
    assert len(single) == len(default) == 40
    assert all(np.array_equal(a, b) for a, b in zip(single, default, strict=True))


@pytest.mark.parametrize("fps", [120.0, 30000 / 1001])
def test_video_writer_makes_h264_the_readers_decode_frame_for_frame(tmp_path, fps):
    """VideoWriter: H.264 (what browsers play) when PyAV has libx264; every frame comes back,
    in order, at the frame rate given (NTSC's 29.97 too), within x264's loss; an odd width or
    height loses its last column or row (4:2:0 chroma)."""
    path = tmp_path / "w.mp4"
    size = (W + 1, H + 1)
    y, x = np.mgrid[0:size[1], 0:size[0]]
    frames = [np.dstack([(x + 4 * i) % 256, (y + 2 * i) % 256, (x + y) % 256]).astype(np.uint8)
              for i in range(24)]
    for k, f in enumerate(frames):  # a bright square that moves: frame order shows
        f[10:20, 10 + 3 * k:20 + 3 * k] = 255
    with VideoWriter(path, fps, size) as writer:
        for f in frames:
            writer.write(f)
    assert writer.codec == ("h264" if video._h264_available() else "mp4v")
    stream = open_video(path)
    assert stream.fps == pytest.approx(fps, rel=1e-4)
    back = [f for _, f in stream]
    assert len(back) == len(frames)
    even = (W + 1 - (W + 1) % 2, H + 1 - (H + 1) % 2) if writer.codec == "h264" else size
    for k, (got, sent) in enumerate(zip(back, frames, strict=True)):
        assert got.shape == (even[1], even[0], 3)
        err = np.abs(got.astype(int) - sent[:even[1], :even[0]]).mean()
        assert err < 6.0, f"frame {k}: mean error {err:.1f} levels"
        assert got[15, 15 + 3 * k].min() > 200  # the square where frame k put it
    # a file that cannot be made: not opened (whichever codec), no exception
    assert not VideoWriter(tmp_path / "no" / "such" / "w.mp4", fps, size).opened
