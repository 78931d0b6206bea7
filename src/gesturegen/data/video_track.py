"""Pose tracks from a video with MediaPipe Holistic: frame sampling, checkpoints to resume."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path

import numpy as np

from gesturegen.data.video_pose import holistic_to_openpose, smooth_track
from gesturegen.files import atomic_path

MEDIAPIPE_VERSION = "0.10.21"  # the last release with mp.solutions and its models in the wheel
LEAN_INSTALL = ("pip install 'numpy<2' absl-py attrs flatbuffers 'protobuf>=4.25.3,<5' "
                f"matplotlib && pip install --no-deps mediapipe=={MEDIAPIPE_VERSION}")
MODEL_COMPLEXITY = 1  # 0 and 2 download their model at start and fail offline
CHECKPOINT_FRAMES = 300  # output frames between checkpoints (20 s of video at 15 fps)
PARTIAL_VERSION = 1



def import_mediapipe():
    """The mediapipe module, or RuntimeError saying how to install it the lean way."""
    try:
        import mediapipe as mp  # optional and heavy: only `gesturegen pose` needs it
        holistic = mp.solutions.holistic
    except (ImportError, AttributeError) as e:
        raise RuntimeError(
            f"pose extraction needs mediapipe {MEDIAPIPE_VERSION} ({e}); it needs numpy < 2, so "
            f"install it with gesturegen in a virtual environment of its own, the lean way "
            f"(see the README): {LEAN_INSTALL}") from e
    return holistic


@contextlib.contextmanager
def _native_stderr_muted(muted: bool = True):
    """Point fd 2 at /dev/null, where mediapipe's C++ side logs its page of start-up warnings
    (from its own threads, at any time); yield a stream to the real stderr for our progress."""
    if not muted:
        yield sys.stderr
        return
    sys.stderr.flush()
    saved = os.dup(2)
    real = os.fdopen(os.dup(saved), "w", buffering=1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield real
    finally:
        real.flush()
        os.dup2(saved, 2)
        os.close(saved)
        real.close()


def _array(landmarks, with_visibility: bool = False):
    if landmarks is None:
        return None
    if with_visibility:
        return np.array([(p.x, p.y, p.z, p.visibility) for p in landmarks.landmark])
    return np.array([(p.x, p.y, p.z) for p in landmarks.landmark])


class HolisticTracker:
    """One MediaPipe Holistic graph in video mode: BGR frames in, (137, 3) keypoints out."""

    def __init__(self, static: bool = False, verbose: bool = False):
        holistic = import_mediapipe()
        self._verbose = verbose
        self._started = False
        with _native_stderr_muted(not verbose):
            self._graph = holistic.Holistic(static_image_mode=static,
                                            model_complexity=MODEL_COMPLEXITY,
                                            smooth_landmarks=False,  # ours is lighter: video_pose
                                            refine_face_landmarks=True)

    def __call__(self, bgr: np.ndarray) -> np.ndarray:
        import cv2  # the runtime's image library

        h, w = bgr.shape[:2]
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self._started:
            res = self._graph.process(rgb)
        else:  # the first frame loads the models, and logs again
            with _native_stderr_muted(not self._verbose):
                res = self._graph.process(rgb)
            self._started = True
        return holistic_to_openpose(_array(res.pose_landmarks, True), _array(res.face_landmarks),
                                    _array(res.left_hand_landmarks),
                                    _array(res.right_hand_landmarks), w, h)

    def close(self):
        self._graph.close()


def open_video(path):
    """(cv2.VideoCapture, fps, frame count or 0); ValueError naming the file if unreadable."""
    import cv2  # the runtime's video reader

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: video file not found")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"{path}: cannot be read as a video; check the file, or convert it "
                         f"with ffmpeg -i {path.name} -c:v libx264 fixed.mp4")
    fps = cap.get(cv2.CAP_PROP_FPS)
    count = int(max(cap.get(cv2.CAP_PROP_FRAME_COUNT), 0))
    if not fps or not np.isfinite(fps) or fps <= 0:
        cap.release()
        raise ValueError(f"{path}: the video stream has no frame rate; re-encode it with "
                         f"ffmpeg -i {path.name} -r 30 fixed.mp4")
    return cap, float(fps), count


def source_frame(k: int, src_fps: float, fps: float) -> int:
    """Index of the video frame shown at output frame k's time (the nearest one)."""
    return int(np.floor(k * src_fps / fps + 0.5))


def _identity(path: Path, fps: float) -> dict:
    st = path.stat()
    return {"video": path.name, "bytes": st.st_size, "mtime_ns": st.st_mtime_ns, "fps": fps,
            "version": PARTIAL_VERSION}


def _load_partial(partial: Path, ident: dict):
    """(raw keypoints so far, next source frame, canvas) of a matching checkpoint, or None."""
    if not partial.is_file():
        return None
    try:
        with np.load(partial, allow_pickle=False) as z:
            if json.loads(str(z["identity"])) != ident:
                return None
            return z["raw"], int(z["next_source"]), tuple(int(v) for v in z["canvas"])
    except (OSError, KeyError, ValueError):
        return None  # a torn or foreign file: start over


def _save_partial(partial: Path, ident: dict, raw, next_source: int, canvas) -> None:
    with atomic_path(partial) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, identity=np.array(json.dumps(ident)), raw=np.asarray(raw, np.float32),
                 next_source=np.int64(next_source), canvas=np.asarray(canvas, np.int64))


def _progress(total: int, initial: int, enabled: bool, name: str, stream):
    from tqdm import tqdm  # progress bars only when shown

    return tqdm(total=total or None, initial=initial, unit="frame", desc=f"pose {name}",
                disable=not enabled, dynamic_ncols=True, file=stream)


def track_video(video, fps: float = 15.0, partial=None, progress: bool = False,
                tracker=None, verbose: bool = False) -> tuple[np.ndarray, dict]:
    """(F, 137, 3) smoothed keypoints of a video at `fps`, F = floor(duration x fps); meta.

    Only the video frames nearest to each output time go through Holistic. With `partial`
    (a file path), raw keypoints are checkpointed every CHECKPOINT_FRAMES frames and when a
    run stops on an exception (Ctrl-C included); a rerun resumes there, and the file is
    removed when the track is done. mediapipe's native logging is shown only if `verbose`.
    """
    video = Path(video)
    cap, src_fps, count = open_video(video)
    ident = _identity(video, fps)
    partial = Path(partial) if partial is not None else None
    state = _load_partial(partial, ident) if partial else None
    raw, next_src, canvas = (list(state[0]), state[1], state[2]) if state else ([], 0, None)
    own = tracker is None
    with _native_stderr_muted(not verbose) as stream:
        try:
            tracker = tracker or HolisticTracker()  # without mediapipe, fails before the bar
            bar = _progress(int(count * fps / src_fps), len(raw), progress, video.name, stream)
            try:
                done = _run(cap, tracker, raw, next_src, canvas, (src_fps, fps), partial, ident,
                            bar)
            finally:
                bar.close()
        finally:
            cap.release()
            if own and tracker is not None:
                tracker.close()
    canvas, n_read = done
    n_out = int(np.floor(n_read * fps / src_fps + 1e-9))
    if n_out < 1 or not raw:
        raise ValueError(f"{video}: no frame could be decoded; the file may be damaged")
    raw = (raw + raw[-1:] * n_out)[:n_out]  # the last frames may round past the video's end
    kp = smooth_track(np.stack(raw), fps)
    if partial:
        with contextlib.suppress(OSError):
            partial.unlink()
    meta = {"fps": float(fps), "canvas": {"width": int(canvas[0]), "height": int(canvas[1])},
            "source": {"video": video.name, "fps": src_fps, "frames": n_read,
                       "tracker": f"mediapipe {MEDIAPIPE_VERSION} holistic"}}
    return kp, meta


def _run(cap, tracker, raw: list, done: int, canvas, rates, partial, ident, bar):
    """Read on from source frame `done`, appending to `raw`; (canvas, source frames handled).

    On any exception (Ctrl-C included) the work so far is checkpointed before it propagates.
    """
    src_fps, fps = rates
    try:
        done = _skip(cap, done, ident["video"])
        last_saved = len(raw)
        while True:
            ok, frame = cap.read()
            if not ok:
                return canvas, done
            canvas = canvas or (frame.shape[1], frame.shape[0])
            if source_frame(len(raw), src_fps, fps) <= done:
                kp = tracker(frame)
                while source_frame(len(raw), src_fps, fps) <= done:  # --fps above the video's
                    raw.append(kp)
                    bar.update(1)
            done += 1  # only now is this frame's work in `raw`
            if partial and len(raw) - last_saved >= CHECKPOINT_FRAMES:
                _save_partial(partial, ident, raw, done, canvas)
                last_saved = len(raw)
    except BaseException:
        if partial and raw:  # stopped: keep what was done for a rerun
            _save_partial(partial, ident, raw, done, canvas)
        raise


def _skip(cap, n: int, video: str) -> int:
    """Step over the first n frames (a resumed run); grab() does not convert them."""
    for i in range(n):
        if not cap.grab():
            raise ValueError(f"{video}: has fewer frames than its checkpoint says ({i} < {n}); "
                             f"delete the partial file and run again")
    return n
