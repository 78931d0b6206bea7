"""Skeleton drawing, MP4 rendering through imageio-ffmpeg's ffmpeg, contact sheets and probing."""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np

from gesturegen import skeleton
from gesturegen.audio import SAMPLE_RATE, ffmpeg_exe, load_audio  # 16 kHz: waves given as arrays
from gesturegen.encode import STDERR_TAIL, Drawer, encode
from gesturegen.encode import tail as _tail
from gesturegen.files import atomic_path

DEFAULT_SIZE = (1280, 720)  # px (width, height), the canvas keypoints are made for
# Canvases a guess picks from, smallest first: the usual video frame sizes (16:9).
COMMON_CANVASES = ((1280, 720), (1920, 1080), (2560, 1440), (3840, 2160))
REFERENCE_HEIGHT = 720  # px; line widths below are for this height and scale with it
BODY_THICKNESS = 4  # px at 720 p
HAND_THICKNESS = 2  # px at 720 p
FACE_THICKNESS = 1  # px at 720 p, a thin contour as in OpenPose renders
SHIFT = 4  # fractional bits of cv2 coordinates: 1/16 px precision for anti-aliased lines
COORD_LIMIT = 1 << 20  # px; larger coordinates are clamped so the fixed-point form fits int32
FACE_COLOR = (255, 255, 255)  # BGR, OpenPose draws the face white
# BGR per finger (thumb .. pinky), the brightest of OpenPose's hand palette for each finger.
FINGER_COLORS = [(0, 0, 255), (0, 255, 255), (150, 255, 0), (255, 150, 0), (255, 0, 255)]
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff"}
X264_ARGS = ["-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p"]
# Rate control by background (benchmarks/bench_render.py, 720p skeleton on a flat colour):
# CRF 23 spends its bits on the flat frames (62 dB Y PSNR); a constant QP of 26 gives 52 dB,
# half the file and a fifth more frames/s. A video background keeps CRF 23, which adapts.
STILL_RATE = ["-qp", "26"]
VIDEO_RATE = ["-crf", "23"]
AUDIO_BLOCK = 1 << 20  # samples (65 s at 16 kHz) written to the soundtrack at a time
# ffmpeg's AAC "fast" coder instead of its default "twoloop" (benchmarks/bench_render.py): 1.17x
# the frames/s of a 720p video with 20 s of recorded speech, and no less faithful at 128 kb/s
# (44 against 41 dB SNR of the decoded speech).
AAC_ARGS = ["-c:a", "aac", "-aac_coder", "fast", "-b:a", "128k"]


class _Painter:
    """Edge lists grouped by colour, so one frame costs a few cv2 calls instead of ~110."""

    def __init__(self, height: int, face_color=FACE_COLOR):
        scale = height / REFERENCE_HEIGHT
        self.body = [(np.array([e]), c) for e, c in zip(skeleton.BODY_EDGES, skeleton.EDGE_COLORS)]
        self.body_thickness = max(1, round(BODY_THICKNESS * scale))
        self.hand_thickness = max(1, round(HAND_THICKNESS * scale))
        self.face_thickness = max(1, round(FACE_THICKNESS * scale))
        self.face = np.array(skeleton.FACE_EDGES)
        self.face_color = tuple(int(v) for v in face_color)
        hand = np.array(skeleton.HAND_EDGES)
        # Finger of an edge: its far point's place within the hand (1..4 thumb, 5..8 index, ...).
        far = hand[:, 1]
        start = np.where(far >= skeleton.HAND_RIGHT.start, skeleton.HAND_RIGHT.start,
                         skeleton.HAND_LEFT.start)
        local = far - start
        finger = (local - 1) // 4
        self.hands = [(hand[finger == k], FINGER_COLORS[k]) for k in range(5)]

    def draw(self, canvas: np.ndarray, kp: np.ndarray) -> np.ndarray:
        kp = np.asarray(kp, dtype=np.float32)
        if kp.shape != (skeleton.NUM_KEYPOINTS, 3):
            raise ValueError(f"expected keypoints of shape (137, 3), got {kp.shape}")
        valid = (kp[:, 2] > 0) & np.isfinite(kp).all(axis=1)
        xy = np.nan_to_num(kp[:, :2]).clip(-COORD_LIMIT, COORD_LIMIT)
        pts = np.rint(xy * (1 << SHIFT)).astype(np.int32)

        def lines(edges, color, thickness):
            edges = edges[valid[edges[:, 0]] & valid[edges[:, 1]]]
            if len(edges):
                cv2.polylines(canvas, list(pts[edges]), False, color, thickness, cv2.LINE_AA, SHIFT)

        lines(self.face, self.face_color, self.face_thickness)
        for edges, color in self.hands:
            lines(edges, color, self.hand_thickness)
        for edges, color in self.body:
            lines(edges, color, self.body_thickness)
        return canvas


def draw_skeleton(canvas: np.ndarray, kp: np.ndarray, face_color=FACE_COLOR) -> np.ndarray:
    """Draw one (137, 3) pose onto a BGR uint8 canvas in place (OpenPose look); returns it.

    Edges with an endpoint of confidence 0 (or a non-finite value) are skipped.
    """
    return _Painter(canvas.shape[0], face_color).draw(canvas, kp)


def fit_keypoints(keypoints: np.ndarray, source=DEFAULT_SIZE, size=DEFAULT_SIZE) -> np.ndarray:
    """Map pixel keypoints made for canvas `source` (w, h) onto `size`: uniform scale, centred."""
    kp = np.array(keypoints, dtype=np.float32, copy=True)
    (sw, sh), (w, h) = source, size
    if (sw, sh) == (w, h):
        return kp
    scale = min(w / sw, h / sh)
    kp[..., 0] = kp[..., 0] * scale + (w - sw * scale) / 2
    kp[..., 1] = kp[..., 1] * scale + (h - sh * scale) / 2
    return kp


def guess_canvas(keypoints) -> tuple[int, int]:
    """The smallest common video size holding every valid point (keypoints that carry no
    canvas, such as OpenPose folders); beyond 4K, the points' extent rounded up to even."""
    kp = np.asarray(keypoints, dtype=np.float32)
    valid = (kp[..., 2] > 0) & np.isfinite(kp).all(axis=-1)
    if not valid.any():
        return DEFAULT_SIZE
    x_max, y_max = kp[..., :2][valid].max(axis=0)
    for w, h in COMMON_CANVASES:
        if x_max <= w and y_max <= h:
            return w, h
    return int(np.ceil(x_max / 2)) * 2, int(np.ceil(y_max / 2)) * 2


def _video_keypoints(keypoints) -> np.ndarray:
    kp = np.asarray(keypoints, dtype=np.float32)
    if kp.ndim != 3 or kp.shape[1:] != (skeleton.NUM_KEYPOINTS, 3):
        raise ValueError(f"expected keypoints of shape (F, 137, 3), got {kp.shape}")
    if len(kp) == 0:
        raise ValueError("no frames to render: the keypoint sequence is empty")
    return kp


def _check_size(size) -> tuple[int, int]:
    w, h = (int(v) for v in size)
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise ValueError(f"video size must be even and at least 16x16 (H.264 yuv420p), got {w}x{h}")
    return w, h


class _Background:
    """Frames to draw on: a flat colour, a still image, or a looping video decoded by ffmpeg."""

    def __init__(self, background, size, fps, color=(0, 0, 0)):
        w, h = size
        self.frame = np.empty((h, w, 3), np.uint8)
        self.proc = None
        if background is None:
            self.frame[:] = color
            return
        path = Path(background)
        if not path.is_file():
            raise ValueError(f"background {path} does not exist or is not a file; "
                             "give an image or a video")
        if path.suffix.lower() in IMAGE_SUFFIXES:
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise ValueError(f"background {path} is not a readable image")
            cv2.resize(image, (w, h), dst=self.frame, interpolation=cv2.INTER_AREA)
            return
        self.path = path
        cmd = [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-nostdin",
               "-stream_loop", "-1", "-i", str(path), "-an", "-sn",
               "-vf", f"fps={fps},scale={w}:{h}", "-f", "rawvideo", "-pix_fmt", "bgr24", "pipe:1"]
        self.err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self.err)
        self.next()  # fail now, before any encoding, if the video cannot be decoded

    def next(self) -> np.ndarray:
        """The frame to draw the next pose on (the same array each call)."""
        if self.proc is not None:
            view, got = memoryview(self.frame).cast("B"), 0
            while got < len(view):
                n = self.proc.stdout.readinto(view[got:])
                if not n:
                    message = _tail(self.err)
                    self.close()
                    raise ValueError(f"background {self.path} could not be decoded as a video "
                                     f"(use an image or a video ffmpeg reads): {message}")
                got += n
        return self.frame

    def close(self):
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc.stdout.close()
            self.err.close()
            self.proc = None


def _write_soundtrack(wav: str, audio, num_samples: int) -> None:
    """The soundtrack as a float32 16 kHz mono WAV, trimmed or zero-padded to `num_samples`;
    written in blocks, so an hour of audio is never copied whole."""
    import soundfile  # lazily: `import gesturegen` and --help stay light

    if isinstance(audio, (str, os.PathLike)):
        wave = load_audio(audio)
    else:
        wave = np.asarray(audio, dtype=np.float32).reshape(-1)
    with soundfile.SoundFile(wav, "w", SAMPLE_RATE, 1, subtype="FLOAT") as f:
        for start in range(0, num_samples, AUDIO_BLOCK):
            block = wave[start:min(num_samples, start + AUDIO_BLOCK)]
            f.write(np.pad(block, (0, min(AUDIO_BLOCK, num_samples - start) - len(block))))


def _encoder_cmd(tmp_out: str, size, fps: float, wav: str | None,
                 still: bool = True) -> list[str]:
    w, h = size
    cmd = [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y",
           "-f", "rawvideo", "-pix_fmt", "yuv420p", "-s", f"{w}x{h}",
           "-framerate", repr(float(fps)), "-i", "pipe:0"]
    if wav:
        cmd += ["-i", wav]
    cmd += ["-map", "0:v:0"] + (["-map", "1:a:0"] if wav else [])
    cmd += X264_ARGS + (STILL_RATE if still else VIDEO_RATE) + (AAC_ARGS if wav else [])
    return cmd + ["-fps_mode", "passthrough", "-movflags", "+faststart", "-f", "mp4",
                  os.path.abspath(tmp_out)]  # absolute: a path starting with '-' is no option


def render_video(keypoints, out_path, fps: float = 15.0, audio=None, size=DEFAULT_SIZE,
                 background=None, progress: bool = False, *, canvas=DEFAULT_SIZE) -> Path:
    """Write an H.264 (+ AAC) MP4 of a (F, 137, 3) keypoint sequence; exactly F video frames.

    `audio` is a file path or a float32 16 kHz wave, trimmed or padded to
    F / fps seconds. `background` is an image or a (looping) video, resized to `size`.
    Keypoints are in pixels of `canvas` (w, h) and are scaled when `size` differs.
    """
    kp = _video_keypoints(keypoints)
    size = _check_size(size)
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    kp = fit_keypoints(kp, canvas, size)
    out_path = Path(out_path)
    with tempfile.TemporaryDirectory(prefix="gesturegen-render-") as tmp_dir:
        wav = None
        if audio is not None:
            wav = os.path.join(tmp_dir, "audio.wav")
            _write_soundtrack(wav, audio, round(len(kp) / fps * SAMPLE_RATE))
        back = _Background(background, size, fps)
        try:
            with atomic_path(out_path) as tmp_out:
                _encode(kp, str(tmp_out), size, fps, wav, back, progress)
        finally:
            back.close()
    return out_path


def _encode(kp, tmp_out, size, fps, wav, back, progress):
    """Draw the frames into yuv420p buffers while a thread pipes them to one ffmpeg process."""
    drawer = Drawer(_Painter(size[1]), back, size)
    encode(_encoder_cmd(tmp_out, size, fps, wav, drawer.still), kp, drawer, progress, tmp_out)


def _crop_box(kp: np.ndarray, margin: float = 0.08):
    """One (x0, y0, x1, y1) box around all valid points of all frames, with a margin."""
    valid = (kp[..., 2] > 0) & np.isfinite(kp).all(axis=-1)
    if not valid.any():
        raise ValueError("no keypoint with confidence > 0 in any frame; nothing to draw")
    xy = kp[..., :2][valid]
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    pad = margin * max(x1 - x0, y1 - y0, 1.0)
    return x0 - pad, y0 - pad, x1 + pad, y1 + pad


def contact_sheet(keypoints, out_png, every: int = 8, columns: int | None = None,
                  tile_height: int = 360, background=(255, 255, 255)) -> Path:
    """A PNG of every `every`-th frame (0, every, ...), each cropped to the person's box
    (one box shared by all frames), tiled in one row, or a grid of `columns` tiles per row."""
    kp = _video_keypoints(keypoints)
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    chosen = kp[::every]
    x0, y0, x1, y1 = _crop_box(chosen)
    scale = tile_height / (y1 - y0)
    tile_w = max(2, int(round((x1 - x0) * scale)))
    cols = len(chosen) if columns is None else max(1, min(int(columns), len(chosen)))
    rows = -(-len(chosen) // cols)
    sheet = np.empty((rows * tile_height, cols * tile_w, 3), np.uint8)
    sheet[:] = background
    painter = _Painter(tile_height, face_color=(90, 90, 90))
    for i, pose in enumerate(chosen):
        r, c = divmod(i, cols)
        tile = sheet[r * tile_height:(r + 1) * tile_height, c * tile_w:(c + 1) * tile_w]
        p = pose.copy()
        p[:, 0] = (p[:, 0] - x0) * scale
        p[:, 1] = (p[:, 1] - y0) * scale
        painter.draw(tile, p)
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        ok, data = cv2.imencode(".png", sheet)
        if not ok:
            raise RuntimeError(f"OpenCV could not encode the contact sheet for {out_png}")
        Path(tmp).write_bytes(data.tobytes())
    return out_png


def _run_ffmpeg(args, what) -> subprocess.CompletedProcess:
    proc = subprocess.run([ffmpeg_exe(), "-hide_banner", "-nostdin"] + args,
                          capture_output=True)
    if proc.returncode != 0:
        tail = proc.stderr.decode("utf-8", "replace").strip()[-STDERR_TAIL:]
        raise RuntimeError(f"ffmpeg could not read {what}: {tail}")
    return proc


def probe(path) -> dict:
    """Streams of a media file, measured with the bundled ffmpeg (it has no ffprobe):
    num_video_frames, video_codec, width, height, fps, audio_codec, audio_duration (s)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist; nothing to probe")
    info = _run_ffmpeg(["-i", str(path), "-f", "null", "-t", "0", "-"], path).stderr.decode(
        "utf-8", "replace")
    out = dict(num_video_frames=0, video_codec=None, audio_codec=None, audio_duration=0.0,
               width=0, height=0, fps=0.0)
    video = re.search(r"Stream #0:\d+.*?: Video: (\w+).*?, (\d+)x(\d+).*?, ([\d.]+) fps", info)
    if video:
        out.update(video_codec=video[1], width=int(video[2]), height=int(video[3]),
                   fps=float(video[4]))
        stats = _run_ffmpeg(["-i", str(path), "-map", "0:v:0", "-c", "copy", "-f", "null", "-"],
                            path).stderr.decode("utf-8", "replace")
        frames = re.findall(r"frame=\s*(\d+)", stats)
        out["num_video_frames"] = int(frames[-1]) if frames else 0
    audio = re.search(r"Stream #0:\d+.*?: Audio: (\w+).*?, (\d+) Hz", info)
    if audio:
        out["audio_codec"], rate = audio[1], int(audio[2])
        pcm = _run_ffmpeg(["-i", str(path), "-map", "0:a:0", "-ac", "1", "-f", "s16le", "-"],
                          path).stdout
        out["audio_duration"] = len(pcm) / 2 / rate  # 2 bytes per mono s16 sample
    return out
