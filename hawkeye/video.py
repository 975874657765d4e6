"""Reading the camera videos: one stream, or the two of a match in step.

Frames are decoded with OpenCV (FFmpeg underneath), as BGR. The detector only needs grey:
``VideoStream.grey_frames`` makes it, from OpenCV's frames or (``decoder="pyav"``) with PyAV
(the same FFmpeg) from the luma plane the decoder produced, with no colour conversion (at
1080p that conversion costs about as much as the decoding).
Nothing ever holds more than a few frames: memory stays flat however long the video is. A
truncated or corrupt file is read as far as it decodes; the stream records where it stopped
so the pipeline can say so.

``StereoReader`` decodes each camera in its own thread (OpenCV releases the GIL while
decoding) into a small bounded queue, so the two decoders overlap with each other and with
whatever consumes the frames. (The pipeline itself reads each camera in its own worker
process, ``hawkeye.workers``; it uses StereoReader for the checks.)
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from hawkeye.errors import InputError

try:
    import av
except ImportError:  # grey frames then come from OpenCV's BGR frames
    av = None

# "opencv" (the pipeline's default): BGR frames made grey (what the detector was tuned on);
# "pyav": the decoder's luma plane, stretched to full range (about 2 ms a 1080p frame less;
# its grey differs from OpenCV's by 1-2 levels, which moves detections by hundredths of a
# pixel and can flip a marginal track decision either way)
DECODERS = ("opencv", "pyav")
FPS_TOLERANCE = 1e-3  # relative: two streams of one match must agree on fps within 0.1 %
QUEUE_FRAMES = 4  # frames buffered per decoding thread


class VideoStream:
    """One video file, read frame by frame.

    fps : frames per second the container claims.   size : (w, h) pixels.
    frame_count : the number of frames the container claims (may be wrong for broken files).
    After iterating: ``frames_read``, ``stopped_early`` (fewer frames decoded than claimed)
    and ``stopped_at`` (the first index that could not be read, or None).
    """

    def __init__(self, path: str | Path, decode_threads: int = 0) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, "video file not found")
        # decode_threads: FFmpeg's decoding threads for OpenCV's capture (0: FFmpeg's choice,
        # one per core). Frame threading costs CPU (on 1080p MPEG-4, 5.5 ms a frame with
        # two threads against 3.8 ms with one): 1 where other work fills the cores.
        params = [cv2.CAP_PROP_N_THREADS, int(decode_threads)] if decode_threads > 0 else []
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_ANY, params)
        if not cap.isOpened():
            cap.release()
            raise InputError(self.path, "not a readable video (FFmpeg cannot open it)")
        ok, first = cap.read()
        if not ok or first is None:
            cap.release()
            raise InputError(self.path, "video has no readable frames")
        self._cap: cv2.VideoCapture | None = cap
        self._first: np.ndarray | None = first
        self.size: tuple[int, int] = (int(first.shape[1]), int(first.shape[0]))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        if not np.isfinite(fps) or fps <= 0:
            cap.release()
            raise InputError(self.path, "video does not state a frame rate")
        self.fps = fps
        self.frame_count = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        self.frames_read = 0
        self.stopped_early = False
        self.stopped_at: int | None = None
        self._started = False

    def __enter__(self) -> VideoStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._first = None

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (index, frame) with frame an (h, w, 3) BGR uint8 array, from frame 0."""
        return self.frames()

    def frames(self, start: int = 0) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (index, frame) from frame ``start`` on; indices count from the video's first
        frame. The frames before ``start`` are grabbed (decoded, not converted), not sought
        by timestamp: an H.264 seek can land on a neighbouring frame, and frame numbers
        must stay exact (the labels, the other stream and the report refer to them)."""
        if self._started:
            raise RuntimeError(f"{self.path}: a VideoStream can be iterated only once")
        self._started = True
        return self._frames(max(int(start), 0))

    def _frames(self, start: int) -> Iterator[tuple[int, np.ndarray]]:
        index = 0
        frame = self._first
        self._first = None
        if start > 0:
            frame = None
            index = self._grab_until(start)
            if index == start:
                frame = self._read_next()
        while frame is not None:
            self.frames_read = index + 1
            yield index, frame
            index += 1
            frame = self._read_next()
        self._finish(index)

    def grey_frames(self, start: int = 0, downscale: int = 1, threads: int = 1,
                    decoder: str = "opencv") -> Iterator[tuple[int, np.ndarray]]:
        """Yield (index, grey) from frame ``start`` on, grey an (h // downscale, w // downscale)
        uint8 array reduced by area averaging. ``decoder``: "opencv" -- OpenCV's BGR frame
        converted to grey; "pyav" -- PyAV's own luma plane, full range (no colour
        conversion: faster; within a grey level or two of OpenCV's, but not equal, see
        DECODERS), when PyAV is installed (``threads``: its FFmpeg decoding threads, 0 =
        FFmpeg's choice). Frames before ``start`` are decoded and dropped, as in
        :meth:`frames`; truncation is recorded the same way (``stopped_early``,
        ``stopped_at``)."""
        if decoder not in DECODERS:
            raise ValueError(f"decoder must be one of {DECODERS}, not {decoder!r}")
        if decoder == "opencv" or av is None:
            return ((i, reduce_grey(f, downscale)) for i, f in self.frames(start))
        if self._started:
            raise RuntimeError(f"{self.path}: a VideoStream can be iterated only once")
        self._started = True
        self.close()  # the OpenCV capture only served the checks
        return self._av_grey(max(int(start), 0), max(int(downscale), 1), int(threads))

    def _av_grey(self, start: int, downscale: int, threads: int
                 ) -> Iterator[tuple[int, np.ndarray]]:
        index = 0
        try:
            container = av.open(str(self.path))
        except av.FFmpegError:
            self._finish(0)
            return
        try:
            stream = container.streams.video[0]
            if threads != 1:
                stream.thread_type = "AUTO"
            stream.codec_context.thread_count = max(threads, 0)
            for frame in _decoded(container, stream):
                if (frame.width, frame.height) != self.size:
                    break
                if index >= start:
                    self.frames_read = index + 1
                    yield index, _grey(frame, downscale)
                index += 1
        finally:
            container.close()
        self._finish(index)

    def _grab_until(self, start: int) -> int:
        """Skip to frame ``start`` (frame 0 is already read); returns the index reached."""
        index = 1
        while index < start and self._cap is not None and self._cap.grab():
            index += 1
        return index

    def _read_next(self) -> np.ndarray | None:
        if self._cap is None:
            return None
        ok, frame = self._cap.read()
        if not ok or frame is None or frame.shape[1::-1] != self.size:
            return None
        return frame

    def _finish(self, index: int) -> None:
        # Containers round their frame count; one frame short of the claim is not an error.
        if self.frame_count and index < self.frame_count - 1:
            self.stopped_early = True
            self.stopped_at = index
        self.close()


def _decoded(container, stream) -> Iterator:
    """PyAV frames of one stream until the end or the first undecodable data."""
    try:
        yield from container.decode(stream)
    except av.FFmpegError:  # truncated or corrupt: read as far as it decodes
        return


def _full_range_lut() -> np.ndarray:
    """Video-range luma (16-235) -> full range (0-255), as a 256-entry table."""
    y = (np.arange(256, dtype=float) - 16.0) * 255.0 / 219.0
    return np.clip(np.round(y), 0, 255).astype(np.uint8)


_FULL_RANGE = _full_range_lut()
_FULL_RANGE_FORMATS = ("yuvj420p", "yuvj422p", "yuvj444p", "yuvj440p")


def _grey(frame, downscale: int) -> np.ndarray:
    """(h // downscale, w // downscale) uint8 full-range luma of a PyAV frame: the decoder's
    own Y plane where the pixel format is 8-bit planar YUV (no conversion), reduced, then
    stretched to full range (on the reduced frame: fewer pixels); else PyAV's conversion."""
    fmt = frame.format.name
    if not (fmt.startswith("yuv") or fmt in ("nv12", "nv21")) or "16" in fmt or "p10" in fmt:
        return reduce_grey(frame.to_ndarray(format="gray"), downscale)
    plane = frame.planes[0]
    y = np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)[: frame.height,
                                                                      : frame.width]
    y = reduce_grey(y, downscale)  # still a view of PyAV's buffer when downscale is 1
    # swscale (and so OpenCV) takes plain YUV as video range unless the stream says full
    if not (fmt in _FULL_RANGE_FORMATS or int(frame.color_range or 0) == 2):
        return cv2.LUT(y, _FULL_RANGE)
    return y if downscale > 1 else y.copy()


def reduce_grey(frame: np.ndarray, downscale: int = 1) -> np.ndarray:
    """BGR (or already grey) uint8 frame -> grey uint8 at 1/downscale (area averaging)."""
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    if downscale > 1:
        h, w = grey.shape
        grey = cv2.resize(grey, (w // downscale, h // downscale), interpolation=cv2.INTER_AREA)
    return grey


def open_video(path: str | Path, decode_threads: int = 0) -> VideoStream:
    """Open a video for reading; InputError(path, ...) if missing, not a video or empty.
    ``decode_threads``: FFmpeg's decoding threads (0: FFmpeg's choice)."""
    return VideoStream(path, decode_threads)


class _Decoder(threading.Thread):
    """Decode one stream into a bounded queue; ``None`` marks the end."""

    def __init__(self, stream: VideoStream, skip: int,
                 transform: Callable[[np.ndarray], np.ndarray] | None) -> None:
        super().__init__(daemon=True, name=f"decode-{stream.path.name}")
        self.stream = stream
        self.skip = skip
        self.transform = transform
        self.queue: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self.stop_event = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            for index, frame in self.stream.frames(self.skip):
                if self.stop_event.is_set():
                    break
                item = self.transform(frame) if self.transform is not None else frame
                if not self._put((index, item)):
                    break
        except BaseException as e:  # surfaced in the consumer's thread
            self.error = e
        finally:
            self._put(None)

    def _put(self, item) -> bool:
        while not self.stop_event.is_set():
            try:
                self.queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def get(self):
        item = self.queue.get()
        if self.error is not None:
            raise self.error
        return item

    def stop(self) -> None:
        self.stop_event.set()
        # drain so a blocked put() can see the event
        while True:
            try:
                self.queue.get_nowait()
            except queue.Empty:
                break
        self.join(timeout=5.0)
        self.stream.close()


class StereoReader:
    """The two streams of a match in step: yields (left_index, left_frame, right_frame).

    The right frame shown with left frame i is right frame i + ``right_offset_frames``
    (formats.md, match.json); a negative offset skips left frames instead. Iteration stops
    when either stream ends. ``stopped_early_at`` is the left index where reading stopped
    because a stream was truncated or corrupt (None if both were read to their end).
    ``start_frame`` (left index, default 0): pairing starts there (left frame start_frame with
    right frame start_frame + offset); indices still count from the videos' first frames.
    ``transform`` (optional) is applied to every frame inside the decoding thread
    (e.g. a grayscale conversion), so that work overlaps too. The two streams must share a
    frame rate, not a frame size (two different cameras): ``sizes`` has each one's (w, h).
    """

    def __init__(self, left_path: str | Path, right_path: str | Path,
                 right_offset_frames: int = 0,
                 transform: Callable[[np.ndarray], np.ndarray] | None = None,
                 start_frame: int = 0) -> None:
        self.left = open_video(left_path)
        try:
            self.right = open_video(right_path)
        except InputError:
            self.left.close()
            raise
        self.offset = int(right_offset_frames)
        self.start_frame = int(start_frame)
        # the first left frame with a partner: right frame first_left + offset >= 0
        self.first_left = max(int(start_frame), -self.offset, 0)
        self.transform = transform
        self._decoders: list[_Decoder] = []
        try:
            self._check()
        except InputError:
            self.close()
            raise
        self.fps = self.left.fps
        self.sizes = {"left": self.left.size, "right": self.right.size}  # (w, h) each
        self.stopped_early_at: int | None = None
        self.frames_yielded = 0

    def _check(self) -> None:
        left, right = self.left, self.right  # sizes may differ: each camera has its own
        if abs(left.fps - right.fps) > FPS_TOLERANCE * left.fps:
            raise InputError(right.path, f"frame rate {right.fps:.3f} fps differs from"
                             f" {left.path.name} ({left.fps:.3f} fps)")
        shorter = right if self.offset >= 0 else left
        if shorter.frame_count and abs(self.offset) >= shorter.frame_count:
            raise InputError(shorter.path, f"right_offset_frames {self.offset} is longer than"
                             f" the video ({shorter.frame_count} frames)")
        if self.start_frame < 0:
            raise InputError(left.path, f"start frame {self.start_frame} is negative")
        if left.frame_count and self.start_frame >= left.frame_count:
            raise InputError(left.path, f"start frame {self.start_frame} is past the end of"
                             f" the video ({left.frame_count} frames)")

    @property
    def frame_count(self) -> int:
        """Left frames that can be paired, by the containers' claims."""
        n_left = self.left.frame_count - self.first_left
        n_right = self.right.frame_count - (self.first_left + self.offset)
        return max(min(n_left, n_right), 0)

    def __enter__(self) -> StereoReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for d in self._decoders:
            d.stop()
        self._decoders = []
        self.left.close()
        self.right.close()

    def __iter__(self) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        left = _Decoder(self.left, self.first_left, self.transform)
        right = _Decoder(self.right, self.first_left + self.offset, self.transform)
        self._decoders = [left, right]
        left.start()
        right.start()
        last_left = -1
        try:
            while True:
                a, b = left.get(), right.get()
                if a is None or b is None:
                    break
                self.frames_yielded += 1
                yield a[0], a[1], b[1]
                last_left = a[0]
        finally:
            for d in self._decoders:
                d.stop()
            self._decoders = []
        self._note_stop(last_left + 1 if last_left >= 0 else self.first_left)

    def _note_stop(self, next_left: int) -> None:
        if self.left.stopped_early or self.right.stopped_early:
            self.stopped_early_at = next_left


def decode_only_rate(left: str | Path, right: str | Path, max_frames: int = 600,
                     transform: Callable[[np.ndarray], np.ndarray] | None = None) -> float:
    """Frames per second (stereo pairs/s) of reading both videos and doing nothing else."""
    with StereoReader(left, right, transform=transform) as reader:
        start = time.perf_counter()
        n = 0
        for _ in reader:
            n += 1
            if n >= max_frames:
                break
        elapsed = time.perf_counter() - start
    return n / elapsed if elapsed > 0 else float("nan")


# --- writing ------------------------------------------------------------------------------

H264_CRF = 23  # x264's constant-quality scale (0 lossless .. 51): its default, visually clean
# 600 frames of the 720p demo (2 busy cores): ultrafast 156 fps, 1.9 MB; veryfast 68 fps,
# 1.2 MB; OpenCV's mp4v 237 fps, 6.8 MB. The replay is a by-product: speed first.
H264_PRESET = "ultrafast"


class VideoWriter:
    """Write BGR frames to an .mp4 file that web browsers play: H.264 (yuv420p, the moov
    atom first so playback starts before the whole file is read) through PyAV's libx264
    when it is there, else OpenCV's MPEG-4 part 2 ('mp4v', which browsers do not play).

    size : (w, h) of the frames given to ``write``; H.264's 4:2:0 chroma needs even sides,
    so an odd last column or row is dropped.   ``codec``: "h264" or "mp4v", what is used.
    Use as a context manager, or call ``close``; ``opened`` says whether it could start.
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int],
                 prefer_h264: bool = True) -> None:
        self.path = Path(path)
        w, h = (int(v) for v in size)
        self._container = self._stream = self._cv = None
        self.codec = "h264" if prefer_h264 and _h264_available() else "mp4v"
        if self.codec == "h264":
            self._open_h264(fps, w - w % 2, h - h % 2)
        else:
            self._cv = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"),
                                       float(fps), (w, h))
        self.frames = 0

    @property
    def opened(self) -> bool:
        return self._stream is not None or (self._cv is not None and self._cv.isOpened())

    def _open_h264(self, fps: float, w: int, h: int) -> None:
        from fractions import Fraction

        # a file that cannot be made leaves the writer not opened, as OpenCV's does (PyAV
        # itself would only fail at the first frame)
        try:
            self.path.open("wb").close()
            self._container = av.open(str(self.path), "w", format="mp4",
                                      options={"movflags": "+faststart"})
        except (av.FFmpegError, OSError):
            return
        stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(
            1001))
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": str(H264_CRF), "preset": H264_PRESET}
        self._stream = stream

    def write(self, frame_bgr: np.ndarray) -> None:
        """Append one (h, w, 3) uint8 BGR frame of the writer's size."""
        if self._stream is not None:
            h, w = self._stream.height, self._stream.width
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame_bgr[:h, :w]),
                                               format="bgr24")
            frame.pts = self.frames
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
        else:
            self._cv.write(frame_bgr)
        self.frames += 1

    def close(self) -> None:
        if self._stream is not None:
            for packet in self._stream.encode():  # flush the encoder's delayed frames
                self._container.mux(packet)
            self._stream = None
        if self._container is not None:
            self._container.close()
            self._container = None
        if self._cv is not None:
            self._cv.release()
            self._cv = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _h264_available() -> bool:
    if av is None:
        return False
    try:
        av.codec.Codec("libx264", "w")
    except Exception:  # noqa: BLE001 - PyAV raises its own error types per version
        return False
    return True
