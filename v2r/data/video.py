"""Reading and writing videos.

Writing goes through the ffmpeg binary that ships in the ``imageio-ffmpeg`` wheel, as H.264 (yuv420p) MP4 that
browsers and phones play; OpenCV's own writers only offer MPEG-4 part 2 here. Reading uses OpenCV, which
decodes H.264/HEVC/MPEG-4/VP8/VP9/MJPEG and applies rotation metadata.
Frames are always RGB uint8 arrays of shape (T, H, W, 3).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from v2r.errors import UserError
from v2r.files import atomic_file


class VideoError(UserError):
    """A video that cannot be read or written; the message names the file and the problem."""


def import_cv2():
    """OpenCV with its own and its ffmpeg's log output off: a broken video must give our one-line error,
    not a screenful of decoder warnings. The variables are read when cv2 is first imported."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
    import cv2

    return cv2


def _ffmpeg() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def write_video(path: str | os.PathLike, frames: np.ndarray, fps: float, crf: int = 18) -> None:
    """Write RGB frames (T, H, W, 3) uint8 to an H.264 MP4, atomically (a temporary name, then a rename)."""
    path = Path(path)
    frames = np.ascontiguousarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise VideoError(f"{path}: frames must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
    if len(frames) == 0:
        raise VideoError(f"{path}: no frames to write")
    t, h, w, _ = frames.shape
    if h % 2 or w % 2:  # yuv420p needs even sides
        frames = np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        h, w = frames.shape[1:3]
    with atomic_file(path, suffix=".mp4") as tmp:  # the muxer ffmpeg picks, whatever path's name
        cmd = [
            _ffmpeg(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
            "-r", f"{fps:g}", "-i", "-", "-c:v", "libx264", "-preset", "veryfast", "-crf", str(crf),
            "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(tmp),
        ]
        proc = subprocess.run(cmd, input=frames.tobytes(), capture_output=True)
        if proc.returncode != 0:
            raise VideoError(f"{path}: ffmpeg failed: {proc.stderr.decode(errors='replace').strip()[-300:]}")


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an RGB uint8 image (H, W, 3) to a PNG atomically."""
    cv2 = import_cv2()
    path = Path(path)
    with atomic_file(path, suffix=".png") as tmp:  # the encoder OpenCV picks
        if not cv2.imwrite(str(tmp), cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)):
            raise VideoError(f"{path}: could not write the image")


def read_video(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Decode every frame of a video → (frames (T, H, W, 3) RGB uint8, frames per second)."""
    cv2 = import_cv2()

    path = Path(path)
    if not path.is_file():
        raise VideoError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise VideoError(f"{path}: the file is empty (0 bytes)")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise VideoError(f"{path}: not a readable video")
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    if not frames:
        raise VideoError(f"{path}: no decodable frames")
    return np.stack(frames), fps
