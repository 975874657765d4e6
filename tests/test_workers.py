"""Per-camera workers: detections in frame order, errors surfaced, clean stops."""

import cv2
import numpy as np
import pytest

from hawkeye.detection import DetectorConfig
from hawkeye.errors import InputError
from hawkeye.workers import BATCH_FRAMES, CameraJob, CameraWorkers


def _grey_step(i: int, size) -> np.ndarray:
    return np.full((size[1], size[0], 3), 20 + 3 * i, np.uint8)


def write_video(path, n: int, size=(160, 96), fps: float = 30.0, frame_of=_grey_step):
    """An MJPG video of n frames ``frame_of(i, size)``; by default, frames whose grey level
    steps with the frame index."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for i in range(n):
        writer.write(frame_of(i, size))
    writer.release()
    return path


@pytest.mark.parametrize("mode", ["processes", "threads"])
def test_workers_give_each_frame_once_in_order_and_stop_cleanly(tmp_path, mode):
    video = write_video(tmp_path / "a.avi", 40)
    jobs = [CameraJob("left", video, None, 30.0, DetectorConfig(downscale=1), start=5),
            CameraJob("right", video, None, 30.0, DetectorConfig(downscale=1), start=8,
                      label_shift=3, max_frames=20)]
    with CameraWorkers(jobs, mode) as workers:
        left, right = workers.streams()
        frames_left = [d for d in left]
        frames_right = [d for d in right]
    assert len(frames_left) == 35 and len(frames_right) == 20
    assert workers.ends["left"].frames == 35 and not workers.ends["left"].stopped_early
    assert workers.ends["right"].timings["decode"] > 0
    assert np.isfinite(workers.ends["left"].peak_rss_mb)


def test_a_bad_video_in_a_worker_is_an_input_error_naming_it(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    jobs = [CameraJob("left", junk, None, 30.0, DetectorConfig(downscale=1))]
    with CameraWorkers(jobs, "processes") as workers, pytest.raises(InputError) as e:
        list(workers.streams()[0])
    assert e.value.path == junk


def test_stopping_early_does_not_hang(tmp_path):
    video = write_video(tmp_path / "a.avi", 60)
    jobs = [CameraJob("left", video, None, 30.0, DetectorConfig(downscale=1))]
    with CameraWorkers(jobs, "processes") as workers:
        first = next(iter(workers.streams()[0]))
    assert first is not None
    assert "left" in workers.ends  # its end came, and it is left to exit: it does
    for w in workers.workers:
        w.join(timeout=10.0)
    assert not any(w.is_alive() for w in workers.workers)


def test_after_an_error_the_workers_are_waited_for(tmp_path):
    video = write_video(tmp_path / "a.avi", 60)
    jobs = [CameraJob("left", video, None, 30.0, DetectorConfig(downscale=1))]
    with pytest.raises(KeyError), CameraWorkers(jobs, "processes") as workers:
        next(iter(workers.streams()[0]))
        raise KeyError("the consumer failed")
    assert not any(w.is_alive() for w in workers.workers)


class _LateQueue:
    """A queue whose message arrives just after the first wait gave up (a loaded machine)."""

    def __init__(self, messages):
        self.messages, self.waits = list(messages), 0

    def get(self, timeout=None):
        import queue

        self.waits += 1
        if self.waits == 1 or not self.messages:
            raise queue.Empty
        return self.messages.pop(0)


class _Exited:
    exitcode = 0

    def is_alive(self):
        return False


def test_a_worker_that_exited_right_after_its_last_message_is_not_an_error():
    from types import SimpleNamespace

    from hawkeye.workers import WorkerEnd

    workers = CameraWorkers.__new__(CameraWorkers)
    workers.jobs, workers.ends = [SimpleNamespace(name="left")], {}
    workers.queues, workers.workers = [_LateQueue([("end", WorkerEnd(frames=3))])], [_Exited()]
    assert list(workers.streams()[0]) == []
    assert workers.ends["left"].frames == 3
    # a worker that exited with nothing left to say is an error that says so
    workers.queues = [_LateQueue([])]
    with pytest.raises(RuntimeError, match="stopped without a word"):
        list(workers.streams()[0])


@pytest.mark.parametrize("mode", ["processes", "threads"])
def test_the_end_arrives_however_long_the_consumer_is_busy(tmp_path, mode):
    """The queue fills while the consumer is busy (the tracker segmenting a long rally);
    the worker must wait to give its end, not drop it."""
    import time

    video = write_video(tmp_path / "a.avi", 75)  # more batches than the queue holds
    jobs = [CameraJob("left", video, None, 30.0, DetectorConfig(downscale=1))]
    with CameraWorkers(jobs, mode) as workers:
        frames = []
        for det in workers.streams()[0]:
            frames.append(det)
            if len(frames) == 3 * BATCH_FRAMES:  # the rest fills the queue, but for the end
                time.sleep(2.5)  # longer than any timeout of the worker's
    assert len(frames) == 75 and workers.ends["left"].frames == 75


def _moving_dot(i: int, size) -> np.ndarray:
    """A bright 4x4 dot crossing a grey background, a few pixels a frame."""
    frame = np.full((size[1], size[0], 3), 60, np.uint8)
    x, y = 10 + 3 * i, 20 + i
    frame[y:y + 4, x:x + 4] = 250
    return frame


@pytest.mark.parametrize("block_mb", [1e-6, 16.0])  # a frame a block; a batch a block
def test_a_block_of_frames_searched_after_its_decoding_gives_the_same_detections(
        tmp_path, monkeypatch, block_mb):
    """The worker decodes a block of frames before it searches them: the detector still
    sees every frame in order, so the detections are those of a detector run frame by frame,
    and they go out in batches of BATCH_FRAMES frames (the last one shorter)."""
    import queue
    import threading

    from hawkeye import detection, video, workers

    path = write_video(tmp_path / "dot.avi", 40, frame_of=_moving_dot)
    reference = detection.ShuttleDetector(None, 30.0, DetectorConfig(downscale=1))
    expected = [reference.detect(f, i) for i, f in video.open_video(path).frames()]
    assert sum(len(d) for d in expected) > 20  # the dot is found
    monkeypatch.setattr(workers, "BLOCK_MB", block_mb)
    job = CameraJob("left", path, None, 30.0, DetectorConfig(downscale=1))
    out = queue.Queue()
    detector = detection.ShuttleDetector(None, 30.0, job.detection)
    end = workers._detect_all(job, video.open_video(path), detector, out, threading.Event())
    batches = [out.get_nowait()[1] for _ in range(out.qsize())]
    assert [len(b) for b in batches] == [BATCH_FRAMES, 40 - BATCH_FRAMES]
    got = [d for b in batches for d in b]
    assert end.frames == 40 and len(got) == 40
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a.frame, b.frame)
        np.testing.assert_array_equal(a.uv_px, b.uv_px)
