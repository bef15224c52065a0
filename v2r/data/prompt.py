"""Prompt clips: a person's demonstration video → the N frames the policy is shown (paper §III-D).

A clip is N frames, first and last always included, evenly spaced *in time* (so variable-frame-rate phone
videos are sampled by their timestamps, not their frame numbers), each centre-cropped to a square and resized
to the model's image size. Centre crop rather than pad: the policy was trained on full square frames, and
black bars would be a strong out-of-distribution cue.

On disk a clip is a safetensors file (readable without v2r: ``safetensors.numpy.load_file``) holding
``frames`` (N, S, S, 3) uint8 RGB and ``times`` (N,) float64 seconds into the source video; its header's
metadata holds a JSON object ``v2r`` with the format, source file, trim range, source size and fps.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from v2r.data.clip import clip_indices
from v2r.data.video import VideoError, import_cv2, write_png
from v2r.files import atomic_file

CLIP_FORMAT = "v2r-prompt-clip/1"
CLIP_SUFFIX = ".safetensors"
BLANK = "blank"  # the paper's no-prompt ablation: every prompt frame black


@dataclass
class PromptClip:
    frames: np.ndarray  # (N, S, S, 3) uint8
    times: np.ndarray  # (N,) seconds
    meta: dict = field(default_factory=dict)


def square_resize(frame: np.ndarray, size: int) -> np.ndarray:
    """Centre-crop an RGB frame (H, W, 3) to a square and resize it to (size, size, 3)."""
    cv2 = import_cv2()

    h, w = frame.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    square = frame[top : top + side, left : left + side]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(square, (size, size), interpolation=interp)


def _checked_video_path(path: str | os.PathLike, start: float | None, end: float | None) -> Path:
    path = Path(path)
    if not path.exists():
        raise VideoError(f"{path}: no such file")
    if not path.is_file():
        raise VideoError(f"{path}: not a file")
    if path.stat().st_size == 0:
        raise VideoError(f"{path}: the file is empty (0 bytes)")
    for name, value in (("--start", start), ("--end", end)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise VideoError(f"{path}: trim {name} {value:g} is not a time in the video (seconds ≥ 0)")
    if start is not None and end is not None and end <= start:
        raise VideoError(f"{path}: trim range --start {start:g} to --end {end:g} is empty")
    return path


def _open_video(path: Path):
    cv2 = import_cv2()

    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise VideoError(f"{path}: not a readable video (unknown format, or the file is corrupt or truncated)")
    return cap


def _ebml_number(buf: bytes, pos: int) -> tuple[int, int, int]:
    """An EBML variable-length number at ``pos`` → (value without its length marker, its byte length, next pos)."""
    if pos >= len(buf) or buf[pos] == 0:
        raise ValueError("not an EBML number")
    length = 9 - buf[pos].bit_length()
    if pos + length > len(buf):
        raise ValueError("cut off")
    return int.from_bytes(buf[pos : pos + length], "big") & ((1 << (7 * length)) - 1), length, pos + length


def _matroska_segment_end(path: Path) -> tuple[bool, int | None]:
    """(whether the file is Matroska/WebM, the offset its Segment ends at: the least size the whole file can have).
    The offset is None where the muxer could not seek back to write the size (a live or piped recording), or the
    header is not one this reads."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if head[:4] != b"\x1a\x45\xdf\xa3":  # the EBML magic
        return False, None
    try:
        header_size, _, pos = _ebml_number(head, 4)
        pos += header_size
        if head[pos : pos + 4] != b"\x18\x53\x80\x67":  # the Segment element
            return True, None
        size, length, pos = _ebml_number(head, pos + 4)
    except ValueError:
        return True, None
    return True, (None if size == (1 << (7 * length)) - 1 else pos + size)  # all ones: size unknown


def decode_frames(path: str | os.PathLike, size: int, start: float | None = None, end: float | None = None,
                  n: int | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Decode a video's frames in [start, end] seconds, each resized with ``square_resize`` → (frames (T, size,
    size, 3), times (T,), info). With ``n``, only the n frames ``sample_by_time`` picks are kept (T = n), so
    memory is n frames whatever the video's length and resolution.

    Two passes: the first reads every frame's timestamp (a variable-frame-rate video has no other index of its
    frames' times), the second converts and resizes only the frames kept."""
    cv2 = import_cv2()

    path = _checked_video_path(path, start, end)
    matroska, segment_end = _matroska_segment_end(path)
    cap = _open_video(path)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        expected = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        times, numbers, stamps = [], [], []  # of the frames in range: times, frame numbers, reported timestamps
        decoded, last_time, past_end = 0, 0.0, False
        while cap.grab():
            stamp = cap.get(cv2.CAP_PROP_POS_MSEC)
            t = stamp / 1000.0
            if decoded > 0:  # a container without timestamps reports 0: count frames; a repeated one keeps its order
                t = max(t if t > 0 else decoded / (fps if fps > 0 else 30.0), last_time + 1e-6)
            decoded += 1
            last_time = t
            if end is not None and t > end + 1e-6:  # the rest is not needed, nor decoded
                past_end = True
                break
            if start is None or t >= start - 1e-6:
                times.append(t)
                numbers.append(decoded - 1)
                stamps.append(stamp)
    finally:
        cap.release()
    # A Matroska (WebM, MKV) file that ends before its Segment does was cut off; OpenCV decodes what is there
    file_size = path.stat().st_size
    if not past_end and matroska and segment_end is not None and file_size < segment_end:
        raise VideoError(f"{path}: truncated: the file has {file_size} of the {segment_end} bytes its header declares")
    if decoded == 0:
        raise VideoError(f"{path}: no decodable frames (not a video, or the file is corrupt)")
    if decoded == 1 and not past_end:
        raise VideoError(f"{path}: only 1 decodable frame (a still image, or audio with cover art?); a prompt needs at least 2")
    # Elsewhere truncation shows as fewer frames than the container lists. Matroska lists none, and OpenCV's
    # estimate (the file's duration, audio included, × the nominal rate) overstates a variable-rate webcam
    # recording's.
    if not past_end and not matroska and expected > 0 and decoded < 0.9 * expected:
        raise VideoError(f"{path}: truncated or corrupt: decoded {decoded} of {expected} frames")
    if start is not None and start > last_time:
        raise VideoError(f"{path}: --start {start:g} s is past the video's end ({last_time:.2f} s)")
    if (start is not None or end is not None) and not times:
        raise VideoError(f"{path}: trim range {start or 0:g}–{end if end is not None else last_time:g} s holds no frame of the video (0–{last_time:.2f} s)")
    if len(times) < 2:
        raise VideoError(f"{path}: only {len(times)} decodable frame{'s' if len(times) != 1 else ''} in range; a prompt needs at least 2")
    keep = np.arange(len(times)) if n is None else sample_by_time(np.asarray(times), n)
    wanted = {numbers[i]: stamps[i] for i in keep}
    frames, source_size = {}, None
    cap = _open_video(path)
    try:
        for number in range(max(wanted) + 1):
            if not cap.grab():
                break
            if number in wanted:
                ok, bgr = cap.retrieve()
                if not ok or abs(cap.get(cv2.CAP_PROP_POS_MSEC) - wanted[number]) > 0.5:
                    break  # a frame that will not convert, or a second pass that does not see the frames the first saw
                source_size = (bgr.shape[1], bgr.shape[0])
                frames[number] = square_resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size)
    finally:
        cap.release()
    if len(frames) < len(wanted):
        raise VideoError(f"{path}: frame {min(set(wanted) - set(frames))} did not decode the same way twice (the file is corrupt)")
    info = {"fps": fps, "decoded_frames": decoded, "source_size": list(source_size), "duration": None if past_end else last_time}
    return np.stack([frames[numbers[i]] for i in keep]), np.asarray(times, np.float64)[keep], info


def sample_by_time(times: np.ndarray, n: int) -> np.ndarray:
    """``n`` sorted frame indices nearest to evenly spaced times from the first to the last frame (both kept)."""
    targets = np.linspace(times[0], times[-1], n)
    idx = np.clip(np.searchsorted(times, targets), 1, len(times) - 1)
    nearer_left = np.abs(times[idx - 1] - targets) <= np.abs(times[idx] - targets)
    idx = np.where(nearer_left, idx - 1, idx)
    idx[0], idx[-1] = 0, len(times) - 1
    return np.sort(idx)


def clip_from_frames(frames: np.ndarray, times: np.ndarray, *, n: int, meta: dict) -> PromptClip:
    idx = sample_by_time(times, n)
    return _clip(frames[idx], times[idx], meta)


def _clip(frames: np.ndarray, times: np.ndarray, meta: dict) -> PromptClip:
    return PromptClip(frames=frames, times=times, meta={"format": CLIP_FORMAT, **meta, "frames": len(frames), "image_size": int(frames.shape[1])})


def clip_from_video(path: str | os.PathLike, *, n: int, size: int, start: float | None = None, end: float | None = None) -> PromptClip:
    frames, times, info = decode_frames(path, size, start, end, n=n)
    return _clip(frames, times, {"source": str(path), "start": start, "end": end, **info})


def capture_camera(index: int, seconds: float, size: int, on_frame=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Record from webcam ``index`` for ``seconds`` (Ctrl-C stops early and keeps what was recorded) →
    (frames (T, size, size, 3), times (T,), info). ``on_frame(count, elapsed)`` is called after each frame."""
    import time

    cv2 = import_cv2()

    cap = cv2.VideoCapture(index)
    if not cap.isOpened():
        raise VideoError(f"camera {index}: cannot be opened (no such device, or it is in use)")
    frames, times = [], []
    start = time.monotonic()
    try:
        while time.monotonic() - start < seconds:
            ok, bgr = cap.read()
            if not ok:
                break
            times.append(time.monotonic() - start)
            frames.append(square_resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size))
            if on_frame:
                on_frame(len(frames), times[-1])
    except KeyboardInterrupt:
        pass
    finally:
        cap.release()
    if len(frames) < 2:
        raise VideoError(f"camera {index}: only {len(frames)} frames captured; a prompt needs at least 2")
    return np.stack(frames), np.asarray(times), {"source": f"camera:{index}", "duration": times[-1]}


def write_clip(path: str | os.PathLike, clip: PromptClip) -> None:
    """Write a clip atomically (temporary name, then rename)."""
    from safetensors.numpy import save_file

    with atomic_file(path) as tmp:
        save_file(
            {"frames": np.ascontiguousarray(clip.frames), "times": np.asarray(clip.times, np.float64)},
            str(tmp),
            metadata={"v2r": json.dumps(clip.meta)},
        )


def read_clip(path: str | os.PathLike) -> PromptClip:
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise VideoError(f"{path}: no such prompt clip")
    try:
        with safe_open(str(path), framework="numpy") as f:
            meta = json.loads((f.metadata() or {}).get("v2r", "{}"))
            frames, times = f.get_tensor("frames"), f.get_tensor("times")
    except Exception as e:  # safetensors raises several types for a corrupt file
        raise VideoError(f"{path}: not a readable prompt clip ({e})") from None
    if meta.get("format") != CLIP_FORMAT or frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise VideoError(f"{path}: not a v2r prompt clip (format {meta.get('format')!r}, frames {frames.dtype} {frames.shape})")
    return PromptClip(frames=frames, times=times, meta=meta)


def load_prompt(source: str | os.PathLike, *, n: int, size: int) -> np.ndarray:
    """What a policy is shown, from ``blank``, a recorded clip (``.safetensors``) or any video → (n, size, size, 3).

    A clip recorded for another frame count or image size is resampled (evenly, first and last kept) and resized.
    """
    if str(source) == BLANK:
        return np.zeros((n, size, size, 3), np.uint8)
    if str(source).endswith(CLIP_SUFFIX):
        return prompt_from_frames(read_clip(source).frames, n=n, size=size)
    return clip_from_video(source, n=n, size=size).frames


def prompt_from_frames(frames: np.ndarray, *, n: int, size: int) -> np.ndarray:
    """Frames of a constant-rate video (T, H, W, 3) → the prompt (n, size, size, 3): evenly spaced, first and
    last kept, square-resized."""
    frames = frames[clip_indices(len(frames), n)]
    if frames.shape[1:3] != (size, size):
        frames = np.stack([square_resize(f, size) for f in frames])
    return frames


def contact_sheet(frames: np.ndarray, path: str | os.PathLike, *, labels: list[str] | None = None, columns: int = 8, scale: int = 1) -> None:
    """A grid PNG of frames (T, H, W, 3), optionally captioned, written atomically."""
    cv2 = import_cv2()

    t, h, w, _ = frames.shape
    columns = min(columns, t)
    rows = -(-t // columns)
    caption = 14 if labels else 0
    h2, w2 = h * scale, w * scale
    sheet = np.full((rows * (h2 + caption + 2), columns * (w2 + 2), 3), 255, np.uint8)
    for i, frame in enumerate(frames):
        r, c = divmod(i, columns)
        y, x = r * (h2 + caption + 2), c * (w2 + 2)
        sheet[y : y + h2, x : x + w2] = cv2.resize(frame, (w2, h2), interpolation=cv2.INTER_NEAREST)
        if labels:
            cv2.putText(sheet, labels[i], (x + 2, y + h2 + 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    write_png(path, sheet)
