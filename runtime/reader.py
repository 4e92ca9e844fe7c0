"""The decoding thread: sampling by spacing, preprocessing into preallocated slots, and
the bounded queue between decoding and inference.

Every `spacing`-th source frame is sampled; the others are only grabbed. A sampled frame
is decoded, centre-cropped and resized into a free slot of a fixed pool (no per-frame
allocation) and queued. The queue holds at most `queue_size` frames:
  * file sources (not live): the reader waits for a free slot; nothing is dropped.
  * live sources (camera, stream, or a file with realtime=True): the oldest queued frame
    is dropped and counted, so latency never grows.
realtime=True also paces a file at its frame rate, as a camera would deliver it.
A live source that delivers no frame for `stall_timeout_s` has stalled: reading ends
with `stalled` set and a problem that says so.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from .geometry import FrameGeometry, display_size
from .sources import DEFAULT_FPS, Source, SourceError, SourceInfo
from .stats import LatencyStats


def fps_applies(info: SourceInfo, realtime: bool = False) -> bool:
    """Whether a frame rate may be given for a source: image sequences, cameras, streams and
    files that report none; for a video file paced as a live source (realtime), the pace.
    A video file's own rate stays the truth of its timestamps and of the annotated video."""
    return info.kind != "video" or info.fps is None or realtime


@dataclass
class FrameSlot:
    """One preallocated sampled frame. image: (1, H, W, 3) uint8 model input; display:
    (h, w, 3) uint8 BGR for drawing, or None when nothing is drawn."""

    image: np.ndarray
    display: np.ndarray | None
    frame_index: int = -1  # index in the source (counting skipped frames)
    timestamp_s: float = 0.0  # position in the source (frame_index / fps for files)
    t_in: float = 0.0  # time.perf_counter() when the frame arrived (frame-in for latencies)
    geometry: FrameGeometry | None = None


class FrameReader:
    """Reads a source in its own thread. Use as an iterator of FrameSlot; give every slot
    back with `release` once its image (and display copy) has been used."""

    def __init__(self, source: Source, *, spacing: int, input_size: tuple[int, int], color_order: str = "RGB",
                 live: bool | None = None, realtime: bool = False, fps: float | None = None, queue_size: int = 4,
                 consumer_slots: int = 1, display_width: int | None = None, max_frames: int | None = None,
                 stall_timeout_s: float | None = None):
        if spacing < 1:
            raise ValueError("spacing must be at least 1")
        for name, value in (("fps", fps), ("stall_timeout_s", stall_timeout_s)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if fps is not None and not fps_applies(source.info, realtime):
            raise ValueError(f"{source.info.name}: a video file keeps its own frame rate ({source.info.fps:g} fps); "
                             f"a rate may only pace it as a live source (realtime)")
        self.source = source
        self.spacing = spacing
        self.input_size = input_size
        self.color_order = color_order
        self.live = source.info.live or realtime if live is None else live
        self.realtime = realtime
        own = source.info.fps if source.info.kind == "video" else None
        self.fps = own or fps or source.info.fps or DEFAULT_FPS  # timestamps of a file, the annotated video
        self.pace_fps = fps or self.fps  # realtime: how fast frames are delivered
        self.queue_size = max(1, queue_size)
        self.max_frames = max_frames
        self.stall_timeout_s = stall_timeout_s if self.live and not realtime else None  # a paced file cannot stall
        self.stalled = False
        info = source.info
        self.geometry = FrameGeometry.plan(info.width, info.height, *input_size)
        self.display_size = display_size(info.width, info.height, display_width) if display_width else None
        W, H = input_size
        # queue + what the consumer holds + the one being filled
        pool = self.queue_size + max(1, consumer_slots) + 1
        self._slots = [FrameSlot(np.zeros((1, H, W, 3), np.uint8),
                                 None if self.display_size is None else
                                 np.zeros((self.display_size[1], self.display_size[0], 3), np.uint8))
                       for _ in range(pool)]
        self._free = deque(self._slots)
        self._ready: deque[FrameSlot] = deque()
        self._cond = threading.Condition()
        self._stop = False
        self._done = False
        self._thread = threading.Thread(target=self._run, name="fhtp-decode", daemon=True)
        self._geometries = {(info.width, info.height): self.geometry}
        self.frames_read = 0  # grabbed from the source
        self.frames_sampled = 0  # every spacing-th frame, counted as it is queued for inference
        self.frames_dropped = 0  # sampled, then dropped because inference was behind (live only)
        self.problem: str | None = None  # why reading stopped early (truncation, decode error)
        # per sampled frame: grab + retrieve + preprocess, and grabbing the frames skipped before it
        self.decode_stats = LatencyStats()
        self.started_at = 0.0

    # ------------------------------------------------------------------ consumer side
    def start(self) -> "FrameReader":
        self.started_at = time.perf_counter()
        self._thread.start()
        return self

    def get(self, timeout: float | None = None) -> FrameSlot | None:
        """The next sampled frame, or None at the end of the source, once stop() was called
        and the queue is empty, or after waiting `timeout` seconds for one."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._ready and not self._done and not self._stop:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)
            if not self._ready:
                return None
            self._cond.notify_all()  # a file's reader may be waiting for room in the queue
            return self._ready.popleft()

    def release(self, slot: FrameSlot) -> None:
        with self._cond:
            self._free.append(slot)
            self._cond.notify_all()

    def __iter__(self):
        """The sampled frames until the source ends, `stop` is called or a live source stalls."""
        while True:
            slot = self.get(self.stall_timeout_s)
            if slot is None:
                with self._cond:
                    timed_out = not self._done and not self._stop
                if timed_out:
                    self._stalled()
                    self.stop(join_timeout_s=0.5)  # the decode thread may be stuck in the source's read
                return
            yield slot

    def _stalled(self) -> None:
        self.stalled = True
        self.problem = f"{self.source.info.name}: no frame for {self.stall_timeout_s:g} s; the source stalled"

    def stop(self, join_timeout_s: float | None = 5.0) -> None:
        """Stop reading (safe from any thread, and from a signal handler with join_timeout_s=None:
        no wait). Frames already queued are still handed out by `get`."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if join_timeout_s is not None and self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=join_timeout_s)

    @property
    def alive(self) -> bool:
        """The decode thread is still running (e.g. blocked in a stalled source's read)."""
        return self._thread.is_alive()

    @property
    def queued(self) -> int:
        return len(self._ready)

    # ------------------------------------------------------------------ reader thread
    def _acquire(self) -> FrameSlot | None:
        with self._cond:
            if self.live and len(self._ready) >= self.queue_size:
                self._free.append(self._ready.popleft())  # drop the oldest: latency must not grow
                self.frames_dropped += 1
            # A file waits for room: the pool's spare slots must not grow the queue past queue_size.
            while (not self._free or len(self._ready) >= self.queue_size) and not self._stop:
                self._cond.wait()
            return None if self._stop else self._free.popleft()

    def _geometry_for(self, frame: np.ndarray) -> FrameGeometry:
        h, w = frame.shape[:2]
        g = self._geometries.get((w, h))
        if g is None:  # an image sequence with mixed sizes: each size gets its own crop
            g = self._geometries[(w, h)] = FrameGeometry.plan(w, h, *self.input_size)
        return g

    def _run(self) -> None:
        import cv2

        try:
            index = 0
            skipped_s = 0.0  # grabbing (decoding) the frames skipped since the last sampled one
            period = 1.0 / self.pace_fps
            while not self._stop:
                if self.max_frames is not None and index >= self.max_frames:
                    break
                if self.realtime:
                    due = self.started_at + index * period
                    delay = due - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                t0 = time.perf_counter()
                if not self.source.grab():
                    if self.stall_timeout_s is not None and time.perf_counter() - t0 >= self.stall_timeout_s:
                        self._stalled()  # the source's own read timeout: no data, not an end
                    else:
                        self.problem = self.source.end_problem()
                    break
                self.frames_read += 1
                arrived = due if self.realtime else t0
                if index % self.spacing:
                    skipped_s += time.perf_counter() - t0
                else:
                    grab_s = time.perf_counter() - t0 + skipped_s
                    skipped_s = 0.0
                    slot = self._acquire()  # may wait for the consumer: not decode time
                    if slot is None:
                        break
                    t0 = time.perf_counter() - grab_s
                    frame = self.source.retrieve()
                    geometry = self._geometry_for(frame)
                    geometry.prepare(frame, slot.image[0], self.color_order)
                    if slot.display is not None:
                        cv2.resize(frame, self.display_size, dst=slot.display, interpolation=cv2.INTER_AREA)
                    slot.frame_index = index
                    # camera/stream: time since start; files (paced or not): position in the file
                    slot.timestamp_s = arrived - self.started_at if self.source.info.live else index / self.fps
                    slot.t_in = arrived
                    slot.geometry = geometry
                    self.decode_stats.add((time.perf_counter() - t0) * 1e3)
                    with self._cond:
                        if self._stop:  # the consumer has stopped taking frames: this one is not sampled
                            self._free.append(slot)
                            break
                        self._ready.append(slot)
                        self.frames_sampled += 1
                        self._cond.notify_all()
                index += 1
        except SourceError as e:
            self.problem = str(e)
        except Exception as e:  # a decoder failure must end the stream, not hang the consumer
            self.problem = f"{self.source.info.name}: reading failed ({type(e).__name__}: {e})"
        finally:
            with self._cond:
                self._done = True
                self._cond.notify_all()
