"""Each camera's decoding and detection in its own worker, the two running in parallel.

A worker opens one video, decodes it to grey at the detector's working resolution
(``VideoStream.grey_frames``) and runs that camera's ``ShuttleDetector`` on every frame, a
block of frames at a time; it sends the detections back in batches of ``BATCH_FRAMES``
frames through a bounded queue (so memory stays flat and a worker never runs far ahead),
then an end message with where the video stopped, its stage times and its peak memory.

Workers are processes by default (``mode="processes"``, started with ``spawn``): decoding
and detection then use both cores without sharing Python's lock. ``mode="threads"`` runs the
same code in threads of this process (no start-up cost; slower on two cores). Either way the
detections are the same: each camera's detector sees its frames in order.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import resource
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from hawkeye.camera import CameraModel
from hawkeye.errors import InputError
from hawkeye.records import Detections
from hawkeye.timing import add_time

# frames of detections sent at once: 0.2 s at 120 fps, the delay a live call waits at most for
# its batch. 24 rather than 12: the main process wakes half as often, and its share of the two
# cores falls from 0.61 to 0.48 ms a stereo pair on the speed bench's match (its tracker runs
# in longer stretches, its caches warm); 48 saves only 0.05 ms more, for 0.2 s more delay
BATCH_FRAMES = 24
QUEUE_BATCHES = 4  # batches a worker may have waiting
# decoded frames a worker holds before it searches them: a batch at 1080p's working
# resolution (24 x 0.5 MB), 8 frames at full resolution
BLOCK_MB = 16.0
POLL_S = 0.2  # how often a blocked put or get looks whether it should give up
MODES = ("processes", "threads")


@dataclass(frozen=True)
class CameraJob:
    """What a worker needs for one camera (all picklable).

    start : first frame index of this video to read.  label_shift : subtracted from the
    video's frame index to give the frame number the detections carry (the right camera's
    offset, so that both cameras' detections carry the left frame they pair with).
    max_frames : stop after this many frames (None: to the end).  decode_threads : FFmpeg
    decoding threads (1 when the two workers already fill the cores).  decoder : see
    ``hawkeye.video.DECODERS``.
    """

    name: str
    video_path: Path
    camera: CameraModel
    fps: float
    detection: object  # hawkeye.detection.DetectorConfig with a definite downscale
    start: int = 0
    label_shift: int = 0
    max_frames: int | None = None
    decode_threads: int = 1
    decoder: str = "opencv"  # hawkeye.video.DECODERS


@dataclass
class WorkerEnd:
    """What a worker reports when it is done."""

    frames: int = 0
    stopped_early: bool = False
    timings: dict = field(default_factory=dict)  # seconds per stage in this worker
    peak_rss_mb: float = float("nan")  # the worker process's peak (threads: this process)
    # the camera's movement checks (detection.CameraWatch.seen): (frame, dx_px, dy_px,
    # response), frame numbers as the detections carry them
    camera_shifts: list = field(default_factory=list)


def _put(out, item, stop) -> bool:
    while not stop.is_set():
        try:
            out.put(item, timeout=POLL_S)
            return True
        except queue.Full:
            continue
    return False


def _status_mb(field: str) -> float | None:
    """A memory field of /proc/self/status (kB there), MB; None where there is none."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def peak_rss_mb() -> float:
    """This process's peak resident memory, MB: VmHWM of /proc/self/status where there is
    one (getrusage's maxrss of a spawned process starts from its parent's, Linux keeps it
    across exec), else getrusage."""
    peak = _status_mb("VmHWM")
    return peak if peak is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mb() -> float:
    """This process's resident memory now, MB (VmRSS; NaN where /proc is not there)."""
    now = _status_mb("VmRSS")
    return now if now is not None else float("nan")


def run_camera(job: CameraJob, out, stop, single_threaded_cv: bool = False) -> None:
    """Decode and detect one camera's video; put ("batch", [Detections, ...]) messages,
    then ("end", WorkerEnd) (also when told to stop), or ("input-error", path, problem) /
    ("error", text)."""
    import cv2

    from hawkeye import detection, video

    if single_threaded_cv:
        cv2.setNumThreads(1)  # the other worker has the other core
    try:
        stream = video.open_video(job.video_path, job.decode_threads)
        detector = detection.ShuttleDetector(job.camera, job.fps, job.detection)
        end = _detect_all(job, stream, detector, out, stop)
        end.stopped_early = stream.stopped_early
        end.timings.update({f"detect: {k}": v for k, v in detector.timings.items()})
        end.peak_rss_mb = peak_rss_mb()
        if detector.watch is not None:
            end.camera_shifts = list(detector.watch.seen)
        # the end is never dropped while the consumer reads on (it may be busy for seconds:
        # segmenting a long rally); after a stop it is collected while the queue drains
        if not _put(out, ("end", end), stop):
            try:
                out.put(("end", end), timeout=1.0)
            except queue.Full:
                pass
    except InputError as e:
        _put(out, ("input-error", str(e.path), e.problem), stop)
    except Exception as e:  # surfaced in the consumer
        _put(out, ("error", f"{job.name} camera worker: {type(e).__name__}: {e}"), stop)


def _detect_all(job: CameraJob, stream, detector, out, stop) -> WorkerEnd:
    """Decode and search the video a block of frames at a time: the block's frames are all
    decoded first, then all searched. (Decoding one frame and searching it in turn, the two
    evict each other's data and code from the core's caches: on the speed bench's 1080p
    match a frame cost about a tenth more of the core that way.) A block is a batch, or
    fewer frames where a batch would hold more than ``BLOCK_MB`` of them (full resolution).
    A live stream's batch is then sent a block's detection after its last frame: 30-40 ms
    at 1080p on the speed bench (its latency's ``detect_s``)."""
    end = WorkerEnd()
    batch: list[Detections] = []
    decoded: list = []
    frames = stream.grey_frames(job.start, detector.d, job.decode_threads, job.decoder)
    t0 = time.perf_counter()
    for index, grey in frames:  # new arrays: a frame is not overwritten by the next
        decoded.append((index - job.label_shift, grey))
        end.frames += 1
        done = job.max_frames is not None and end.frames >= job.max_frames
        full = len(batch) + len(decoded) >= BATCH_FRAMES
        if not (done or full or len(decoded) * grey.nbytes >= BLOCK_MB * 1e6):
            continue
        t0 = add_time(end.timings, "decode", t0)
        batch += [detector.detect(g, label) for label, g in decoded]
        decoded = []
        t0 = add_time(end.timings, "detect", t0)
        if done or full:
            if not _put(out, ("batch", batch), stop):
                return end
            batch = []
            t0 = time.perf_counter()  # waiting for the consumer is not work
        if done:
            return end
    t0 = add_time(end.timings, "decode", t0)
    batch += [detector.detect(g, label) for label, g in decoded]
    add_time(end.timings, "detect", t0)
    if batch:
        _put(out, ("batch", batch), stop)
    return end


class CameraWorkers:
    """Run one :class:`CameraJob` per camera in parallel; iterate their detections.

    ``streams()`` gives one iterator of per-frame Detections per job, in frame order;
    ``ends`` holds each job's :class:`WorkerEnd` once its iterator is exhausted. Use as a
    context manager: leaving it stops the workers (see :meth:`close`).
    """

    def __init__(self, jobs: list[CameraJob], mode: str = "processes") -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        self.jobs = jobs
        self.mode = mode
        self.ends: dict[str, WorkerEnd] = {}
        if mode == "processes":
            ctx = mp.get_context("spawn")
            self.stop = ctx.Event()
            self.queues = [ctx.Queue(QUEUE_BATCHES) for _ in jobs]
            self.workers = [ctx.Process(target=run_camera, args=(j, q, self.stop, True),
                                        name=f"hawkeye-{j.name}", daemon=True)
                            for j, q in zip(jobs, self.queues, strict=True)]
        else:
            self.stop = threading.Event()
            self.queues = [queue.Queue(QUEUE_BATCHES) for _ in jobs]
            self.workers = [threading.Thread(target=run_camera, args=(j, q, self.stop),
                                             name=f"hawkeye-{j.name}", daemon=True)
                            for j, q in zip(jobs, self.queues, strict=True)]

    def __enter__(self) -> CameraWorkers:
        for w in self.workers:
            w.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close(wait=exc[0] is not None)

    def streams(self) -> list[Iterator[Detections]]:
        return [self._received(k) for k in range(len(self.jobs))]

    def _received(self, k: int) -> Iterator[Detections]:
        job, q, worker = self.jobs[k], self.queues[k], self.workers[k]
        while True:
            try:
                msg = q.get(timeout=POLL_S)
            except queue.Empty:
                if worker.is_alive():
                    continue
                msg = self._last_words(job, q, worker)
            if msg[0] == "batch":
                yield from msg[1]
            elif msg[0] == "end":
                self.ends[job.name] = msg[1]
                return
            elif msg[0] == "input-error":
                raise InputError(msg[1], msg[2])
            else:
                raise RuntimeError(msg[1])

    @staticmethod
    def _last_words(job: CameraJob, q, worker) -> tuple:
        """The message of a worker found stopped: it may have put its last batch or its end
        just before it exited, after the wait above gave up (a loaded machine)."""
        try:
            return q.get(timeout=1.0)
        except queue.Empty:
            code = getattr(worker, "exitcode", None)
            raise RuntimeError(f"the {job.name} camera worker stopped without a word"
                               + (f" (exit code {code})" if code is not None else "")) from None

    def close(self, wait: bool = True) -> None:
        """Stop the workers; the end messages still in the queues (a worker stopped before
        its video ended) are kept in ``ends``. With ``wait`` (as after an error) every
        worker is waited for, and a process that does not stop within 10 s is terminated.
        Without, a process whose end has come is left to exit by itself: its interpreter's
        exit takes a few tenths of a second, which the caller spends on the line calls
        instead (the process is reaped when the next one starts, or at exit)."""
        self.stop.set()
        deadline = time.monotonic() + 10.0
        for job, q, w in zip(self.jobs, self.queues, self.workers, strict=True):
            leave = False
            while w.is_alive() and time.monotonic() < deadline:
                self._drain(job, q)
                leave = not wait and self.mode == "processes" and job.name in self.ends
                if leave:
                    break
                if wait or self.mode != "processes":
                    w.join(timeout=POLL_S)
                else:  # its end is on the way: take it as it comes, not when the process exits
                    self._drain(job, q, wait_s=POLL_S)
            self._drain(job, q)
            if self.mode == "processes":
                if not leave:
                    if w.is_alive():
                        w.terminate()
                    w.join(timeout=1.0)
                q.close()

    def _drain(self, job: CameraJob, q, wait_s: float = 0.0) -> None:
        """Take the messages waiting in q (the first within ``wait_s``), keeping an end."""
        while True:
            try:
                msg = q.get(timeout=wait_s) if wait_s > 0 else q.get_nowait()
            except (queue.Empty, OSError, ValueError):
                return
            wait_s = 0.0
            if msg[0] == "end":
                self.ends.setdefault(job.name, msg[1])
