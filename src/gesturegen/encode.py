"""Frames to ffmpeg: yuv420p frames updated only where the skeleton moved, piped by a thread."""

from __future__ import annotations

import queue
import subprocess
import sys
import tempfile
import threading

import cv2
import numpy as np

try:
    import fcntl  # POSIX only; used to enlarge the pipe to ffmpeg, an optimisation
except ImportError:  # Windows
    fcntl = None

PIPE_SIZE = 1 << 20  # bytes; a larger pipe lets ffmpeg read a whole frame per wake-up
IN_FLIGHT = 3  # yuv frames between the drawing thread and the writer thread (~4 MB at 720p)
STDERR_TAIL = 1500  # characters of ffmpeg's stderr quoted in an error


def tail(err_file) -> str:
    """The end of a captured stderr file, for an error message."""
    err_file.seek(0)
    text = err_file.read().decode("utf-8", "replace").strip()
    return text[-STDERR_TAIL:] or "(no message)"


def grow_pipe(pipe) -> None:
    """Enlarge a pipe to PIPE_SIZE where the OS allows it (Linux); elsewhere do nothing."""
    if fcntl is None:
        return
    try:
        fcntl.fcntl(pipe.fileno(), 1031, PIPE_SIZE)  # F_SETPIPE_SZ; best effort
    except OSError:
        pass


def planes(yuv: np.ndarray, w: int, h: int):
    """Y (h, w), U and V (h/2, w/2) views of one flat I420 frame."""
    n = w * h
    return (yuv[:n].reshape(h, w), yuv[n:n + n // 4].reshape(h // 2, w // 2),
            yuv[n + n // 4:].reshape(h // 2, w // 2))


def put_i420(yuv: np.ndarray, bgr: np.ndarray, box) -> None:
    """Convert the even-aligned box (x0, y0, x1, y1) of a BGR frame into a flat I420 frame.

    I420 subsamples chroma per 2x2 block, so an even-aligned box converts to exactly the
    bytes a whole-frame cv2.cvtColor writes there (a test checks this)."""
    x0, y0, x1, y1 = box
    h, w = bgr.shape[:2]
    rw, rh = x1 - x0, y1 - y0
    roi = cv2.cvtColor(bgr[y0:y1, x0:x1], cv2.COLOR_BGR2YUV_I420).reshape(-1)
    y, u, v = planes(yuv, w, h)
    n = rw * rh
    y[y0:y1, x0:x1] = roi[:n].reshape(rh, rw)
    u[y0 // 2:y1 // 2, x0 // 2:x1 // 2] = roi[n:n + n // 4].reshape(rh // 2, rw // 2)
    v[y0 // 2:y1 // 2, x0 // 2:x1 // 2] = roi[n + n // 4:].reshape(rh // 2, rw // 2)


def union(a, b):
    if a is None or b is None:
        return a if b is None else b
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


class Drawer:
    """Draws poses into pooled I420 frames. On a still background (a colour or an image) only
    the box the previous and the new skeleton cover is restored, drawn and converted; a video
    background changes every pixel, so its frames are converted whole."""

    def __init__(self, painter, background, size):
        self.painter, self.back = painter, background
        self.w, self.h = size
        self.still = background.proc is None
        self.canvas = np.array(background.next())  # drawn on; equals the background off-box
        self.pad = painter.body_thickness + 2  # px an anti-aliased line reaches past its ends
        self.box = None  # where the canvas differs from the background
        self.blank = np.empty(self.w * self.h * 3 // 2, np.uint8)
        if self.still:
            put_i420(self.blank, self.canvas, (0, 0, self.w, self.h))

    def new_frame(self) -> list:
        """[flat I420 buffer, box where it differs from the background]."""
        return [self.blank.copy(), None]

    def _pose_box(self, kp: np.ndarray):
        valid = (kp[:, 2] > 0) & np.isfinite(kp).all(axis=1)
        if not valid.any():
            return None
        xy = kp[valid, :2]
        (x0, y0), (x1, y1) = xy.min(axis=0) - self.pad, xy.max(axis=0) + self.pad
        x0, y0 = max(0, int(x0) // 2 * 2), max(0, int(y0) // 2 * 2)
        x1, y1 = min(self.w, -(-int(x1 + 1) // 2) * 2), min(self.h, -(-int(y1 + 1) // 2) * 2)
        return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None

    def draw(self, frame: list, kp: np.ndarray) -> None:
        """Make `frame` show pose `kp` on the next background frame."""
        if not self.still:
            np.copyto(self.canvas, self.back.next())
            self.painter.draw(self.canvas, kp)
            cv2.cvtColor(self.canvas, cv2.COLOR_BGR2YUV_I420,
                         dst=frame[0].reshape(self.h * 3 // 2, self.w))
            return
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            self.canvas[y0:y1, x0:x1] = self.back.frame[y0:y1, x0:x1]
        self.painter.draw(self.canvas, kp)
        self.box = self._pose_box(np.asarray(kp, np.float32))
        dirty = union(frame[1], self.box)
        if dirty is not None:
            put_i420(frame[0], self.canvas, dirty)
        frame[1] = self.box


def _write_all(pipe, full: queue.Queue, free: queue.Queue, failed: list) -> None:
    """Writer thread: pipe each queued frame to ffmpeg (the write releases the GIL, so the
    next frame is drawn meanwhile); after a failed write keep recycling frames unwritten."""
    while (frame := full.get()) is not None:
        if not failed:
            try:
                pipe.write(frame[0].data)
            except (BrokenPipeError, OSError) as e:
                failed.append(e)
        free.put(frame)


def encode(cmd: list, kp, drawer: Drawer, progress: bool, label: str) -> None:
    """Run ffmpeg `cmd` reading raw I420 frames on stdin, one per pose in `kp`; the poses are
    drawn on this thread while a writer thread feeds the pipe."""
    poses = kp
    if progress:
        from tqdm import tqdm  # lazily, and only for a shown bar: its import costs ~16 ms

        poses = tqdm(kp, file=sys.stderr, unit="frame", desc="render", leave=False, delay=1.0)
    free, full, failed = queue.Queue(), queue.Queue(), []
    for _ in range(IN_FLIGHT):
        free.put(drawer.new_frame())
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=err,
                                stdout=subprocess.DEVNULL)
        grow_pipe(proc.stdin)
        writer = threading.Thread(target=_write_all, args=(proc.stdin, full, free, failed),
                                  daemon=True)
        writer.start()
        try:
            for pose in poses:
                if failed:
                    break  # ffmpeg died; its exit status and stderr below say why
                frame = free.get()
                drawer.draw(frame, pose)
                full.put(frame)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        finally:
            full.put(None)
            writer.join()
            try:
                proc.stdin.close()
            except (BrokenPipeError, OSError):
                pass
        rc = proc.wait()
        if rc != 0 or failed:  # exit 0 after refusing frames would be a silently short video
            raise RuntimeError(f"ffmpeg failed (exit status {rc}, stopped reading frames: "
                               f"{bool(failed)}) writing {label}: {tail(err)}")
