"""`v2r record` on videos the test makes: several containers and codecs, rotation, variable frame rate, and
broken inputs, each with its error message."""

import subprocess

import numpy as np
import pytest
from safetensors.numpy import load_file
from typer.testing import CliRunner

from v2r.cli import app
from v2r.data.prompt import load_prompt, read_clip, sample_by_time
from v2r.data.video import _ffmpeg

runner = CliRunner()
W, H, T, FPS = 96, 64, 30, 15


def frames_with_clock(t=T, w=W, h=H):
    """Frame i: a white bar whose x position encodes i, and a red vertical stripe left of it (to see rotation);
    both inside the centre square that recording keeps."""
    frames = np.zeros((t, h, w, 3), np.uint8)
    for i in range(t):
        x = int(34 + i * 40 / max(t - 1, 1))
        frames[i, :, x : x + 6] = 255
        frames[i, :, 24:30] = (255, 0, 0)
    return frames


def encode(path, frames, args, fps=FPS, pre=()):
    t, h, w, _ = frames.shape
    cmd = [_ffmpeg(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", *args, str(path)]
    subprocess.run(cmd, input=frames.tobytes(), check=True)
    return path


CODECS = {
    "h264.mp4": ["-c:v", "libx264", "-pix_fmt", "yuv420p"],
    "hevc.mov": ["-c:v", "libx265", "-pix_fmt", "yuv420p", "-tag:v", "hvc1", "-x265-params", "log-level=error"],
    "mpeg4.mp4": ["-c:v", "mpeg4", "-q:v", "2"],
    "vp8.webm": ["-c:v", "libvpx", "-b:v", "1M"],
    "vp9.webm": ["-c:v", "libvpx-vp9", "-b:v", "1M"],
    "mjpeg.avi": ["-c:v", "mjpeg", "-q:v", "2"],
}


def bar_x(frame):
    """Column of the white bar in a decoded (square-cropped, resized) frame."""
    bright = (frame.astype(int).sum(-1) > 600).mean(0)
    return float(np.argmax(bright))


@pytest.mark.parametrize("name", sorted(CODECS))
def test_record_reads_common_formats(tmp_path, name):
    video = encode(tmp_path / name, frames_with_clock(), CODECS[name])
    out = tmp_path / "clip.safetensors"
    result = runner.invoke(app, ["record", str(video), "-o", str(out), "--frames", "6", "--image-size", "32"])
    assert result.exit_code == 0, result.output
    tensors = load_file(str(out))  # readable without v2r
    assert tensors["frames"].shape == (6, 32, 32, 3) and tensors["frames"].dtype == np.uint8
    times = tensors["times"]
    assert times[0] == pytest.approx(0, abs=1e-6) and times[-1] == pytest.approx((T - 1) / FPS, abs=0.02)
    assert np.all(np.diff(times) > 0)
    assert (tmp_path / "clip.png").is_file()
    # first and last frames are included: the bar moves left to right across the clip
    xs = [bar_x(f) for f in tensors["frames"]]
    assert xs == sorted(xs) and xs[-1] > xs[0]


def test_rotation_metadata_is_honoured(tmp_path):
    plain = encode(tmp_path / "plain.mp4", frames_with_clock(), CODECS["h264.mp4"])
    rotated = tmp_path / "portrait.mp4"
    subprocess.run([_ffmpeg(), "-y", "-loglevel", "error", "-display_rotation", "90", "-i", str(plain), "-c", "copy", str(rotated)], check=True)
    clip = read_clip(_record(tmp_path, rotated, "--image-size", "32", "--frames", "4"))
    assert clip.meta["source_size"] == [H, W]  # portrait after rotation
    # the red stripe, vertical in the landscape frames, is horizontal once rotated
    for frames in (read_clip(_record(tmp_path, plain, "--image-size", "32", "--frames", "4")).frames, clip.frames):
        red = (frames[0, :, :, 0] > 150) & (frames[0, :, :, 1] < 100)
        assert red.any()
    rows, cols = red.any(1), red.any(0)
    assert rows.sum() < 8 and cols.sum() > 24


@pytest.mark.parametrize("tag", ["arib-std-b67", "smpte2084"])
def test_hdr_video_decodes_as_its_sdr_original(tmp_path, tag):
    """What a phone records in HDR (an iPhone: HLG; HDR10: PQ), made from an SDR video as BT.2408 maps SDR white
    to HDR reference white. OpenCV 5.1's decoder converts it back to SDR; OpenCV 4.9 decoded such frames dim and
    grey (mean error 19 and 27 levels, white at 213 and 161)."""
    frames = frames_with_clock()
    frames[frames.max(-1) == 0] = (90, 110, 140)  # a scene's colours
    frames[:, 40:, 34:62] = (40, 160, 60)
    sdr = encode(tmp_path / "sdr.mp4", frames, CODECS["h264.mp4"])
    hdr = encode(tmp_path / "hdr.mp4", frames, [
        "-vf", f"zscale=tin=bt709:pin=bt709:min=bt709:rin=tv:t={tag}:p=bt2020:m=bt2020nc:r=tv:npl=203,format=yuv420p10le",
        "-c:v", "libx264", "-color_trc", tag, "-color_primaries", "bt2020", "-colorspace", "bt2020nc"])
    reference, decoded = (read_clip(_record(tmp_path, v, "--image-size", "32", "--frames", "6")) for v in (sdr, hdr))
    assert np.abs(decoded.frames.astype(float) - reference.frames).mean() < 12
    assert decoded.frames.max() > 240


def variable_rate_video(tmp_path, times, name, codec):
    """Frames shown at the given times (the last for 1 s), via ffmpeg's concat demuxer."""
    import cv2

    frames = frames_with_clock(t=len(times))
    lines = []
    for i, f in enumerate(frames):
        p = tmp_path / f"f{i:02d}.png"
        cv2.imwrite(str(p), f[..., ::-1])
        dur = (times[i + 1] - times[i]) if i + 1 < len(times) else 1.0
        lines += [f"file '{p}'", f"duration {dur}"]
    concat = tmp_path / "list.txt"
    concat.write_text("\n".join(lines) + f"\nfile '{tmp_path / f'f{len(times) - 1:02d}.png'}'\n")
    out = tmp_path / name
    subprocess.run([_ffmpeg(), "-y", "-loglevel", "error", "-f", "concat", "-safe", "0", "-i", str(concat), "-fps_mode", "vfr", *codec, str(out)], check=True)
    return out


def test_variable_frame_rate_samples_by_time(tmp_path):
    # 20 frames in the first second, then 4 frames over the next 4 seconds
    times = np.concatenate([np.arange(20) / 20, 1 + np.arange(1, 5)])
    assert list(sample_by_time(times, 3)) == [0, 20, 23]  # 0 s, 2 s (nearest to 2.5 s), 5 s; by frame number it would be ~12
    vfr = variable_rate_video(tmp_path, times, "vfr.mp4", CODECS["h264.mp4"])
    clip = read_clip(_record(tmp_path, vfr, "--frames", "3", "--image-size", "32"))
    assert clip.times[1] >= 1.5  # in the slow part; by frame number it would be frame ~12, at 0.6 s


def test_a_variable_rate_webm_is_not_taken_for_a_truncated_one(tmp_path):
    # a webcam that slows down in low light: 30 frames at 30 fps, then 20 at 10 fps. WebM stores no frame count,
    # and OpenCV's estimate (duration × nominal rate) is nearly twice the frames there are
    times = np.concatenate([np.arange(30) / 30, 1 + np.arange(20) / 10])
    webm = variable_rate_video(tmp_path, times, "webcam.webm", CODECS["vp8.webm"])
    for name in ("webcam.webm", "webcam.mp4"):  # a Matroska file is known by its content, not its name
        (tmp_path / name).write_bytes(webm.read_bytes())
        clip = read_clip(_record(tmp_path, tmp_path / name, "--frames", "4", "--image-size", "32"))
        assert clip.times[-1] >= times[-1] - 0.05 and clip.meta["decoded_frames"] >= 45  # all of it, to the end


def test_a_piped_webm_without_a_declared_size_records(tmp_path):
    # a muxer writing to a pipe cannot seek back to fill in the Segment's size, so it declares it unknown
    piped = tmp_path / "piped.webm"
    frames = frames_with_clock(t=30)
    cmd = [_ffmpeg(), "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{W}x{H}", "-r", str(FPS), "-i", "-", *CODECS["vp8.webm"], "-f", "webm", "-"]
    piped.write_bytes(subprocess.run(cmd, input=frames.tobytes(), capture_output=True, check=True).stdout)
    assert b"\x18\x53\x80\x67\x01\xff\xff\xff\xff\xff\xff\xff" in piped.read_bytes()[:100]  # Segment, size unknown
    clip = read_clip(_record(tmp_path, piped, "--frames", "4", "--image-size", "32"))
    assert clip.meta["decoded_frames"] == 30


def test_only_the_sampled_frames_are_kept(tmp_path, monkeypatch):
    import cv2

    import v2r.data.prompt as prompt

    video = encode(tmp_path / "v.mp4", frames_with_clock(t=60), CODECS["h264.mp4"])
    cap, frames, times = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG), [], []  # every frame, the plain way
    while (frame := cap.read())[0]:
        frames.append(prompt.square_resize(cv2.cvtColor(frame[1], cv2.COLOR_BGR2RGB), 32))
        times.append(cap.get(cv2.CAP_PROP_POS_MSEC) / 1000)
    cap.release()
    converted = []
    open_video = prompt._open_video

    class Counting:  # the capture, counting the frames converted to pixels
        def __init__(self, cap):
            self.cap = cap

        def retrieve(self):
            converted.append(1)
            return self.cap.retrieve()

        def read(self):
            converted.append(1)
            return self.cap.read()

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(prompt, "_open_video", lambda path: Counting(open_video(path)))
    clip = prompt.clip_from_video(video, n=5, size=32)
    idx = sample_by_time(np.asarray(times), 5)
    assert len(converted) == 5 and np.array_equal(clip.frames, np.stack(frames)[idx]) and np.allclose(clip.times, np.asarray(times)[idx])


def test_trim(tmp_path):
    video = encode(tmp_path / "v.mp4", frames_with_clock(), CODECS["h264.mp4"])
    clip = read_clip(_record(tmp_path, video, "--start", "0.5", "--end", "1.5", "--frames", "5", "--image-size", "32"))
    assert clip.times[0] >= 0.5 - 1e-6 and clip.times[-1] <= 1.5 + 1e-6


def _record(tmp_path, video, *args):
    out = tmp_path / "clip.safetensors"
    result = runner.invoke(app, ["record", str(video), "-o", str(out), *args])
    assert result.exit_code == 0, result.output
    return out


def broken_inputs(tmp_path):
    good = encode(tmp_path / "good.mp4", frames_with_clock(), ["-c:v", "libx264", "-pix_fmt", "yuv420p"])
    (tmp_path / "empty.mp4").write_bytes(b"")
    (tmp_path / "text.mp4").write_text("this is not a video\n" * 50)
    data = good.read_bytes()
    (tmp_path / "truncated.mp4").write_bytes(data[: len(data) // 2])  # moov atom at the end: cut off
    faststart = encode(tmp_path / "fs.mp4", frames_with_clock(t=60), ["-c:v", "libx264", "-pix_fmt", "yuv420p", "-movflags", "+faststart"])
    fs = faststart.read_bytes()
    (tmp_path / "truncated_fs.mp4").write_bytes(fs[: len(fs) * 2 // 3])  # header intact, frames cut
    webm = encode(tmp_path / "w.webm", frames_with_clock(t=60), CODECS["vp8.webm"]).read_bytes()
    (tmp_path / "truncated.webm").write_bytes(webm[: len(webm) * 2 // 3])  # OpenCV decodes what is there, silently
    encode(tmp_path / "one.mp4", frames_with_clock(t=1), ["-c:v", "libx264", "-pix_fmt", "yuv420p"])
    return {
        "missing.mp4": "no such file",
        "empty.mp4": "empty (0 bytes)",
        "text.mp4": "not a readable video",
        "truncated.mp4": "not a readable video",
        "truncated_fs.mp4": "truncated or corrupt",
        "truncated.webm": f"truncated: the file has {len(webm) * 2 // 3} of the {len(webm)} bytes",
        "one.mp4": "only 1 decodable frame",
    }


def test_broken_inputs_get_one_line_errors(tmp_path):
    for name, message in broken_inputs(tmp_path).items():
        out = tmp_path / f"{name}.safetensors"
        result = runner.invoke(app, ["record", str(tmp_path / name), "-o", str(out)])
        assert result.exit_code == 2, (name, result.output)
        assert message in result.output and name in result.output, (name, result.output)
        assert "Traceback" not in result.output
        assert not out.exists() and not out.with_suffix(".png").exists(), name
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporaries left


def test_trim_outside_the_video(tmp_path):
    video = encode(tmp_path / "v.mp4", frames_with_clock(), CODECS["h264.mp4"])
    for args, message in [(["--start", "10"], "past the video's end"), (["--start", "3", "--end", "1"], "is empty"),
                          (["--start", "-1"], "--start -1 is not a time"), (["--end", "inf"], "--end inf is not a time")]:
        result = runner.invoke(app, ["record", str(video), "-o", str(tmp_path / "c.safetensors"), *args])
        assert result.exit_code == 2 and message in result.output, result.output


def test_paths_with_brackets_are_named_whole(tmp_path):
    for name in ("demo [abc123].mp4", "a[/b].mp4"):  # yt-dlp names files "Title [id].mp4"; Rich would read tags
        result = runner.invoke(app, ["record", str(tmp_path / name), "-o", str(tmp_path / "c.safetensors")])
        assert result.exit_code == 2 and f"{name}: no such file" in result.output.replace("\n", ""), result.output


def test_trim_decodes_no_further_than_its_end(tmp_path):
    from v2r.data.prompt import decode_frames

    video = encode(tmp_path / "v.mp4", frames_with_clock(), CODECS["h264.mp4"])
    whole = decode_frames(video, 32)[2]
    trimmed = decode_frames(video, 32, end=0.5)[2]
    assert trimmed["decoded_frames"] < whole["decoded_frames"] / 2 and trimmed["duration"] is None


def test_bad_arguments(tmp_path):
    result = runner.invoke(app, ["record", "x.mp4", "-o", str(tmp_path / "c.mp4")])
    assert result.exit_code == 2 and "is a .safetensors file" in result.output
    result = runner.invoke(app, ["record", "-o", str(tmp_path / "c.safetensors")])
    assert result.exit_code == 2 and "either a video file or --camera" in result.output
    result = runner.invoke(app, ["record", "--camera", "97", "--seconds", "0.1", "-o", str(tmp_path / "c.safetensors")])
    assert result.exit_code == 2 and "camera 97" in result.output
    result = runner.invoke(app, ["record", "--camera", "0", "--start", "1", "-o", str(tmp_path / "c.safetensors")])
    assert result.exit_code == 2 and "with --camera, use --seconds" in result.output
    video = encode(tmp_path / "v.mp4", frames_with_clock(), CODECS["h264.mp4"])
    result = runner.invoke(app, ["record", str(video), "--frames", "0", "-o", str(tmp_path / "c.safetensors")])
    assert result.exit_code == 2 and "--frames 0: a prompt needs at least 2 frames" in result.output
    result = runner.invoke(app, ["record", str(video), "--image-size", "0", "-o", str(tmp_path / "c.safetensors")])
    assert result.exit_code == 2 and "--image-size" in result.output
    (tmp_path / "d.safetensors").mkdir()
    result = runner.invoke(app, ["record", str(video), "-o", str(tmp_path / "d.safetensors")])
    assert result.exit_code == 2 and "is a directory" in result.output and "Traceback" not in result.output
    result = runner.invoke(app, ["record", str(video), "-o", str(video / "new" / "c.safetensors")])  # a parent that is a file
    assert result.exit_code == 2 and "v.mp4 is a file, not a folder" in result.output.replace("\n", ""), result.output
    assert not (tmp_path / "c.safetensors").exists()


def test_load_prompt_from_clip_video_and_blank(tmp_path):
    video = encode(tmp_path / "v.mp4", frames_with_clock(), CODECS["h264.mp4"])
    clip_path = _record(tmp_path, video, "--frames", "8", "--image-size", "48")
    from_clip = load_prompt(clip_path, n=4, size=32)
    from_video = load_prompt(video, n=4, size=32)
    assert from_clip.shape == from_video.shape == (4, 32, 32, 3)
    assert [bar_x(f) for f in from_clip] == sorted(bar_x(f) for f in from_clip)
    assert not load_prompt("blank", n=4, size=32).any()
