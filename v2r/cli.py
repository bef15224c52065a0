"""The ``v2r`` command line: a thin layer over library functions.

Heavy imports (torch, pybullet, cv2) happen inside the commands so that ``v2r --help`` is instant.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape

app = typer.Typer(
    help="Vid2Robot: a robot policy that watches a prompt video of a task and does the same task.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="rich",
)
console = Console()
err_console = Console(stderr=True)


@app.callback()
def _root() -> None:
    """Vid2Robot: a robot policy that watches a prompt video of a task and does the same task.

    Start with [b]v2r rollout --prompt examples/prompts/...[/b] (a shipped checkpoint in PyBullet), or see each
    command's --help for examples.
    """


def user_errors(fn):
    """Expected user errors (bad file, wrong checkpoint, ...) become one red line and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from v2r.errors import UserError

        try:
            return fn(*args, **kwargs)
        except UserError as e:
            err_console.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)  # messages hold paths: "[x]" in one is text
            raise typer.Exit(code=2)

    return wrapper


DECODING_HELP = ("Vid2Robot's bins → action: ensemble (the default: expectation of the mean distribution that the last 4 chunks "
                 "predicted for this step, ACT's temporal ensemble), expectation (mean of each motion dimension's bins of the newest chunk) or argmax (the paper's). "
                 "BC-Z averages its last 4 chunks' outputs under ensemble and runs its newest chunk under the other two.")
TERMINATE_AFTER_HELP = ("A terminate counts once the policy says it at this many consecutive steps; before that the arm holds still for a step "
                        "(1: the paper's loop). Under the ensemble decoding consecutive steps share chunks, so the sayings are not independent.")


@app.command()
@user_errors
def info(
    preset: str = typer.Option("tiny", help="Model preset: tiny (CPU) or paper (the paper's sizes)."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON object instead of tables."),
    tasks: bool = typer.Option(False, "--tasks", help="List the benchmark's task suites and their task names instead."),
) -> None:
    """Module output shapes and parameter counts of a preset, in the layout of the paper's Table IV; or, with
    --tasks, the names that --task and --suite take.

    [b]Examples[/b]

      v2r info --preset paper

      v2r info --preset tiny --json

      v2r info --tasks
    """
    from v2r.info import model_info, print_model_info, print_tasks, task_suites

    report = task_suites() if tasks else model_info(preset)
    if tasks and not json_out:
        print_tasks(report, console)
    elif json_out:
        import json

        typer.echo(json.dumps(report, indent=1))
    else:
        print_model_info(report, console)


@app.command()
@user_errors
def collect(
    out: Path = typer.Option(..., "--out", help="Dataset directory (created; rerun the same command to resume)."),
    suite: str = typer.Option("paper9", help="Task suite: paper9, all or transfer."),
    episodes: int = typer.Option(100, help="Number of episodes (split over tasks and embodiments)."),
    embodiment: str = typer.Option("both", help="robot, human (hindsight) or both (robot + hindsight + co-located)."),
    seed: int = typer.Option(0, min=0, help="Seeds every episode (episode i gets its seeds from (seed, i))."),
    workers: int = typer.Option(1, help="Parallel worker processes, each with its own PyBullet client."),
    image_size: int = typer.Option(128, "--image-size", help="Camera image side in pixels."),
    perturb: float = typer.Option(0.0, help="Per-step chance that the robot expert's execution is perturbed (a pause or a nudge; DART) while its own action is recorded."),
    stop_when_done: bool = typer.Option(False, "--stop-when-done", help="The robot expert terminates as soon as terminating succeeds (the task is done), before its retreat."),
    retry: float = typer.Option(0.0, help="Chance that a robot episode of an object task starts with a missed grasp (closes above the object, lifts empty, opens) and then tries again."),
    preview: bool = typer.Option(False, "--preview", help="Also write preview.png: a contact sheet per task."),
) -> None:
    """Run the scripted robot expert and the simulated human hand in PyBullet → a paired dataset.

    Writes one MP4, the actions, proprioception and a JSON record per episode, and one index.json; failed expert episodes are counted but kept out. Rerunning the same command resumes without duplicates.

    With [b]--embodiment both[/b], each group of four episodes of a task holds two robot episodes, one hindsight and one co-located human episode (sharing the first robot episode's scene).

    [b]Examples[/b]

      v2r collect --out data/paper9 --suite paper9 --episodes 200 --workers 2

      v2r collect --out data/all --suite all --episodes 1000 --embodiment both --workers 2 --preview
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
    from rich.table import Table

    from v2r.collect import collect as run_collect
    from v2r.collect import write_preview

    bar = Progress(TextColumn("[bold]collect[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TimeRemainingColumn(), TextColumn("{task.fields[last]}"), console=console)
    handle = bar.add_task("collect", total=None, last="")

    def on_start(total: int) -> None:  # the options are good: a bad one is an error line with no bar above it
        bar.update(handle, total=total)
        bar.start()

    def on_episode(rec: dict, done: int, total: int) -> None:
        mark = "[green]ok[/]" if rec.get("success") else ("[yellow]skip[/]" if rec.get("skipped") else "[red]fail[/]")
        bar.update(handle, completed=done, total=total, last=f"{mark} {rec['task']} ({rec['source']})")

    try:
        summary = run_collect(out, suite=suite, episodes=episodes, embodiment=embodiment, seed=seed,
                              workers=workers, image_size=image_size, perturb=perturb,
                              stop_when_done=stop_when_done, retry=retry, progress=on_episode, on_start=on_start)
    except KeyboardInterrupt:
        summary = None
    finally:
        if bar.live.is_started:
            bar.stop()
    if summary is None:
        err_console.print(f"[yellow]interrupted[/]: {escape(str(out))} is a valid partial dataset; rerun the same command to finish it")
        raise typer.Exit(code=130)

    table = Table(title=escape(f"{out}  ({suite}, {embodiment})"))
    for col in ("task", "embodiment", "episodes", "failed", "success", "frames", "worker s"):
        table.add_column(col, justify="left" if col in ("task", "embodiment") else "right")
    tot_ok = tot_fail = tot_frames = 0
    tot_s = 0.0
    for key, row in summary["rows"].items():
        task, emb = key.split("|")
        n = row["ok"] + row["failed"]
        secs = row.get("seconds", 0.0)
        table.add_row(task, emb, str(row["ok"]), str(row["failed"]), f"{row['ok'] / n:.0%}" if n else "-",
                      str(row["frames"]), f"{secs:.1f}")
        tot_ok, tot_fail, tot_frames = tot_ok + row["ok"], tot_fail + row["failed"], tot_frames + row["frames"]
        tot_s += secs
    n = tot_ok + tot_fail
    table.add_section()
    table.add_row("total", "", str(tot_ok), str(tot_fail), f"{tot_ok / n:.0%}" if n else "-", str(tot_frames),
                  f"{tot_s:.1f}")
    console.print(table)
    console.print(f"this run: {summary['episodes_run']} episodes, {summary['frames_run']} frames in "
                  f"{summary['seconds']:.1f} s = {summary['episodes_per_min']:.1f} episodes/min")
    if preview:
        console.print(f"preview: {write_preview(out)}", markup=False)


@app.command()
@user_errors
def train(
    data: Path = typer.Option(..., "--data", help="Dataset directory written by `v2r collect`."),
    out: Path = typer.Option(..., "--out", help="Run directory: metrics.jsonl and checkpoints/."),
    preset: Optional[str] = typer.Option(None, help="Model preset: tiny (CPU) or paper (the paper's sizes, for GPUs) (default: tiny, or the checkpoint's with --resume)."),
    policy: Optional[str] = typer.Option(None, help="Policy to train: vid2robot or bcz (default: vid2robot, or the checkpoint's with --resume)."),
    steps: Optional[int] = typer.Option(None, help="Optimizer steps (default: the preset's)."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Samples per step over all processes (default: the preset's)."),
    lr: Optional[float] = typer.Option(None, help="Peak learning rate after warmup (default: the preset's; BC-Z: its published constant rate)."),
    warmup_steps: Optional[int] = typer.Option(None, "--warmup-steps", help="Linear warmup steps (default: the preset's; BC-Z: none)."),
    seed: Optional[int] = typer.Option(None, min=0, help="Seed of the weights, the data split and every batch (default: 0, or the checkpoint's with --resume)."),
    mixture: Optional[str] = typer.Option(None, help="Pair-source weights, e.g. robot=0.6,hindsight=0.2,colocated=0.2 (default: 90/5/5)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint, with its options."),
    no_tcc: bool = typer.Option(False, "--no-tcc", help="Switch off the temporal cycle-consistency loss."),
    no_vvcl: bool = typer.Option(False, "--no-vvcl", help="Switch off the video-video contrastive loss."),
    no_vtcl: bool = typer.Option(False, "--no-vtcl", help="Switch off the video-text contrastive loss (BC-Z: its language loss, its only auxiliary one)."),
    no_aux: bool = typer.Option(False, "--no-aux", help="Switch off all three auxiliary losses."),
    init_vit: Optional[Path] = typer.Option(None, "--init-vit", help="Pretrained ViT weights (timm names, safetensors)."),
    init_from: Optional[Path] = typer.Option(None, "--init-from", help="Start a new run from a trained policy checkpoint: its model and recipe (options given here override the recipe), a fresh optimizer and schedule."),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="Side of the frames in pixels (default: the preset's)."),
    patch_size: Optional[int] = typer.Option(None, "--patch-size", help="Pixels per ViT patch side (default: the preset's)."),
    state_frames: Optional[int] = typer.Option(None, "--state-frames", help="Robot frames the policy sees at each step, k (default: the preset's)."),
    fusion_depth: Optional[int] = typer.Option(None, "--fusion-depth", help="Layers of the state-prompt encoder (default: the preset's; the paper's is 4)."),
    decoder_depth: Optional[int] = typer.Option(None, "--decoder-depth", help="Layers of the action decoder (default: the preset's; the paper's is 4)."),
    hold_steps: Optional[int] = typer.Option(None, "--hold-steps", help="Steps past an episode's end, holding its last frame, that final-step draws may land on (default: the preset's)."),
    terminate_weight: Optional[float] = typer.Option(None, "--terminate-weight", help="Weight of a terminate action's mode target in the action loss; every other target weighs 1 (default: the preset's)."),
    precision: str = typer.Option("auto", help="auto (bf16 autocast where the hardware has it, else fp32), bf16 or fp32."),
    device: Optional[str] = typer.Option(None, help="cpu or cuda (default: cuda when available)."),
    log_every: Optional[int] = typer.Option(None, "--log-every", help="Steps between metrics lines."),
    val_every: Optional[int] = typer.Option(None, "--val-every", help="Steps between validation passes."),
    checkpoint_every: Optional[int] = typer.Option(None, "--checkpoint-every", help="Steps between checkpoints."),
    keep_checkpoints: int = typer.Option(3, "--keep-checkpoints", help="Newest step checkpoints to keep (0 = all)."),
) -> None:
    """Train a policy on a paired dataset; resumable, bf16, and multi-GPU under torchrun.

    Ctrl-C (or SIGTERM) writes a checkpoint and exits with code 130; --resume continues exactly where it stopped.

    [b]Examples[/b]

      v2r train --data data/paper9 --out runs/tiny

      v2r train --data data/paper9 --out runs/tiny --resume

      v2r train --data data/paper9 --out runs/no-aux --no-aux --steps 5000

      v2r train --data data/paper9-9600 --out runs/warm --init-from checkpoints/vid2robot-tiny --steps 7200 --lr 2e-4

      torchrun --nproc-per-node 8 -m v2r train --data data/all --preset paper --out runs/paper --device cuda
    """
    from v2r.train import AUX_LOSSES, TrainOptions
    from v2r.train import train as run_training

    disabled = AUX_LOSSES if no_aux else tuple(n for n, off in zip(AUX_LOSSES, (no_tcc, no_vvcl, no_vtcl)) if off)
    opts = TrainOptions(
        data=data, out=out, preset=preset, policy=policy, steps=steps, batch_size=batch_size, lr=lr, mixture=mixture,
        disable_losses=disabled, seed=seed, init_vit=init_vit, init_from=init_from, image_size=image_size, patch_size=patch_size, state_frames=state_frames,
        fusion_depth=fusion_depth, decoder_depth=decoder_depth, terminate_weight=terminate_weight, precision=precision, device=device, resume=resume,
        log_every=log_every, val_every=val_every, checkpoint_every=checkpoint_every, keep_checkpoints=keep_checkpoints,
        extra_train={k: v for k, v in (("warmup_steps", warmup_steps), ("final_hold_steps", hold_steps)) if v is not None},
    )
    result = run_training(opts, console)
    if result.status == "interrupted":
        raise typer.Exit(code=130)


@app.command()
@user_errors
def average(
    checkpoints: list[Path] = typer.Argument(..., help="Two or more checkpoint directories with a common start, e.g. one `--init-from` fine-tune under several --seed."),
    out: Path = typer.Option(..., "--out", help="The checkpoint directory to write; must not exist yet."),
) -> None:
    """Average the weights of fine-tunes of one checkpoint into a new checkpoint (a model soup).

    Fine-tunes that differ only in their training seed land near each other, and the average of their weights
    is one working model that pools several runs (on the benchmark, about as good as its members' mean).
    Checkpoints without a common start recorded in their config.json (`v2r train --init-from`) are refused: the
    weights of networks trained apart do not average.

    [b]Example[/b]

      v2r average runs/warm-s0/checkpoints/last runs/warm-s1/checkpoints/last --out runs/warm-soup

      v2r eval --checkpoint runs/warm-soup --suite paper9
    """
    from v2r.checkpoint import average_checkpoints

    written = average_checkpoints(checkpoints, out)
    console.print(f"averaged {len(checkpoints)} checkpoints' weights → {written}", markup=False, highlight=False)


@app.command()
@user_errors
def pretrain(
    data: Path = typer.Option(..., "--data", help="Dataset directory written by `v2r collect` (with per-pixel classes)."),
    out: Path = typer.Option(..., "--out", help="The .safetensors file to write: the image encoder alone, in timm names."),
    preset: str = typer.Option("tiny", help="Model preset whose image encoder to pretrain."),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="Side of the frames in pixels (default: the preset's)."),
    patch_size: Optional[int] = typer.Option(None, "--patch-size", help="Pixels per ViT patch side (default: the preset's)."),
    steps: int = typer.Option(2000, help="Optimizer steps."),
    batch_size: int = typer.Option(256, "--batch-size", help="Frames per step."),
    lr: float = typer.Option(1e-3, help="Peak learning rate (cosine to 1/50 of it)."),
    seed: int = typer.Option(0, min=0, help="Seed of the weights and batches; also the data split, which must match `v2r train --seed`."),
    precision: str = typer.Option("auto", help="auto (bf16 autocast where the hardware has it, else fp32), bf16 or fp32."),
) -> None:
    """Pretrain the image encoder on a dataset's frames: what each patch shows, where the gripper is.

    A stand-in for the paper's pretrained ViT, which cannot be downloaded here. The targets come from the
    simulator (per-pixel scene classes and proprioception, stored by `v2r collect`); only the training split of
    `v2r train` with the same --seed is used. Load the result with `v2r train --init-vit`.

    [b]Example[/b]

      v2r pretrain --data data/paper9 --out runs/vit-tiny.safetensors

      v2r train --data data/paper9 --out runs/tiny --init-vit runs/vit-tiny.safetensors
    """
    from v2r.pretrain import PretrainOptions
    from v2r.pretrain import pretrain as run_pretraining

    run_pretraining(PretrainOptions(data=data, out=out, preset=preset, image_size=image_size, patch_size=patch_size,
                                    steps=steps, batch_size=batch_size, lr=lr, seed=seed, precision=precision), console)


@app.command()
@user_errors
def record(
    input: Optional[Path] = typer.Argument(None, help="A video file: MP4/MOV (H.264, HEVC, MPEG-4), WebM (VP8/VP9), AVI (MJPEG)..."),
    output: Path = typer.Option(..., "--output", "-o", help="The prompt clip to write (.safetensors); a contact sheet .png goes beside it."),
    start: Optional[float] = typer.Option(None, help="Trim: first second of the demonstration."),
    end: Optional[float] = typer.Option(None, help="Trim: last second of the demonstration."),
    camera: Optional[int] = typer.Option(None, help="Record from webcam N instead of a file."),
    seconds: float = typer.Option(10.0, help="With --camera: how long to record (Ctrl-C stops early)."),
    preset: str = typer.Option("tiny", help="Take the frame count and image size from this model preset."),
    frames: Optional[int] = typer.Option(None, help="Frames in the clip (default: the preset's prompt frames)."),
    image_size: Optional[int] = typer.Option(None, min=1, help="Side of the square frames (default: the preset's)."),
) -> None:
    """Turn a phone/webcam video of a person doing a task into a prompt clip.

    The clip is N frames, first and last included, evenly spaced in time, centre-cropped to a square and
    resized; a contact-sheet PNG of the frames is written beside it.

    [b]Examples[/b]

      v2r record phone.mp4 -o prompts/open_drawer.safetensors

      v2r record demo.mov -o clip.safetensors --start 1.5 --end 6 --preset paper

      v2r record --camera 0 --seconds 8 -o webcam.safetensors
    """
    from v2r.config import get_preset
    from safetensors import SafetensorError

    from v2r.data.prompt import CLIP_SUFFIX, capture_camera, clip_from_frames, clip_from_video, contact_sheet, write_clip
    from v2r.errors import UserError
    from v2r.files import unwritable_reason

    if output.suffix != CLIP_SUFFIX:
        raise UserError(f"{output}: a prompt clip is a {CLIP_SUFFIX} file")
    if reason := unwritable_reason(output):
        raise UserError(f"{output}: {reason}")
    if (input is None) == (camera is None):
        raise UserError("give either a video file or --camera N")
    if camera is not None and (start is not None or end is not None):
        raise UserError("--start/--end trim a video file; with --camera, use --seconds")
    m = get_preset(preset).model
    n = frames if frames is not None else m.prompt_frames
    size = image_size if image_size is not None else m.image_size
    if n < 2:
        raise UserError(f"--frames {n}: a prompt needs at least 2 frames (first and last)")
    if camera is not None:
        with console.status(f"recording camera {camera} for {seconds:g} s (Ctrl-C stops)") as status:
            video, times, info = capture_camera(camera, seconds, size, on_frame=lambda k, t: status.update(f"camera {camera}: {k} frames, {t:.1f} s"))
        clip = clip_from_frames(video, times, n=n, meta=info)
    else:
        with console.status(escape(f"decoding {input}")):
            clip = clip_from_video(input, n=n, size=size, start=start, end=end)
    sheet = output.with_suffix(".png")
    try:  # a full disk, or a folder changed while decoding: one line, not a traceback
        write_clip(output, clip)
        contact_sheet(clip.frames, sheet, labels=[f"{t:.2f}s" for t in clip.times], scale=max(1, 96 // size))
    except (OSError, SafetensorError) as e:
        raise UserError(f"{output}: cannot write the clip ({e})") from None
    console.print(f"wrote {output} ({n} frames of {size}×{size}, {clip.times[0]:.2f}–{clip.times[-1]:.2f} s) and {sheet}", markup=False)


@app.command()
@user_errors
def rollout(
    prompt: list[str] = typer.Option(..., help="A prompt video (MP4, MOV, WebM, ...), a clip from `v2r record`, or 'blank'. Repeat to chain tasks."),
    checkpoint: Optional[Path] = typer.Option(None, help="Checkpoint directory (default: the shipped Vid2Robot)."),
    task: Optional[str] = typer.Option(None, help="Build this task's scene and judge success (default: a scene with every main object)."),
    scene_seed: int = typer.Option(0, min=0, help="Scene seed: layout, distractors, colours, light, camera jitter."),
    max_steps: int = typer.Option(120, min=1, help="Control steps in all (5 Hz by default)."),
    out: Path = typer.Option(Path("out/rollout"), help="Directory for rollout.mp4, frames.png and result.json."),
    precision: str = typer.Option("auto", help="auto (measured best per model width), fp32 or bf16."),
    device: str = typer.Option("cpu", help="Where the policy runs: cpu or cuda (the simulator always runs on the CPU)."),
    decoding: Optional[str] = typer.Option(None, help=DECODING_HELP),
    terminate_after: int = typer.Option(1, "--terminate-after", help=TERMINATE_AFTER_HELP),
) -> None:
    """Run a checkpoint in PyBullet, prompted by a video, until the policy terminates.

    Writes OUT/rollout.mp4 (the prompt beside the robot's camera), OUT/frames.png (six of its frames) and
    OUT/result.json (steps, success, milestones).

    [b]Examples[/b]

      v2r rollout --prompt examples/prompts/human/open_middle_drawer.mp4 --task "open middle drawer"

      v2r rollout --prompt my_phone_video.mp4 --scene-seed 3

      v2r rollout --prompt examples/prompts/human/open_middle_drawer.mp4 --prompt examples/prompts/human/close_middle_drawer.mp4   (chained)

      v2r rollout --prompt blank --task "open middle drawer"   (the paper's no-prompt ablation)
    """
    from v2r.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint, training_camera
    from v2r.data.prompt import load_prompt
    from v2r.rollout import prepare_for_inference, run_rollout, write_rollout
    from v2r.sim.env import Env
    from v2r.train import resolve_device

    path = checkpoint or DEFAULT_CHECKPOINT
    model, config, _, meta = load_checkpoint(path, device=str(resolve_device(device, 0)))
    m = config.model
    prompts = [load_prompt(p, n=m.prompt_frames, size=m.image_size) for p in prompt]
    model, precision = prepare_for_inference(model, precision, decoding=decoding)
    render_size, control_hz = training_camera(meta)
    with Env(task, scene_seed, render_size, control_hz=control_hz) as env, console.status(escape(f"rolling out {path.name} on {task or 'all objects'}")):
        result = run_rollout(model, env, prompts, max_steps=max_steps, terminate_after=terminate_after)
    summary = write_rollout(out, prompts, result, fps=control_hz, extra={"checkpoint": str(path), "prompts": prompt, "task": task, "scene_seed": scene_seed, "precision": precision, "device": device,
                                                                         "decoding": model.decoding, "terminate_after": terminate_after})
    verdict = ""
    if "success" in summary:
        reached = [k for k, v in summary["milestones"].items() if v]
        verdict = f"; [b]{'success' if summary['success'] else 'failure'}[/] (milestones: {', '.join(reached) or 'none'})"
    console.print(
        f"{result.steps} steps, {'terminated' if result.terminated else 'step limit reached'}{verdict}; "
        f"policy {result.policy_ms:.1f} ms/step, loop {result.control_hz:.1f} Hz → {escape(str(out / 'rollout.mp4'))}, {escape(str(out / 'result.json'))}"
    )


@app.command("eval")
@user_errors
def eval_command(
    checkpoint: Optional[list[Path]] = typer.Option(None, help="Checkpoint(s) to compare, one row each (default: the shipped Vid2Robot)."),
    suite: str = typer.Option("paper9", help="paper9 (Table I), transfer (Table III) or no-prompt (blank prompts)."),
    task: Optional[list[str]] = typer.Option(None, help="Only these tasks of the suite (repeat the option)."),
    prompts: str = typer.Option("robot,human", help="Prompt sources, comma-separated: robot, human."),
    trials: int = typer.Option(10, help="Rollouts per task and prompt source."),
    seed: int = typer.Option(0, min=0, help="Evaluation seed: scenes and prompt videos (always disjoint from training)."),
    workers: int = typer.Option(1, help="Parallel processes."),
    max_steps: int = typer.Option(120, min=1, help="Control steps per rollout."),
    precision: str = typer.Option("auto", help="auto, fp32 or bf16."),
    device: str = typer.Option("cpu", help="Where the policy runs: cpu or cuda (the simulator always runs on the CPU)."),
    decoding: Optional[str] = typer.Option(None, help=DECODING_HELP),
    terminate_after: int = typer.Option(1, "--terminate-after", help=TERMINATE_AFTER_HELP),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Where the report goes (default: OUT/eval_<suite>.json)."),
    out: Path = typer.Option(Path("out/eval"), help="Directory for the report, the bar chart and a few rollout videos per task."),
    videos: bool = typer.Option(True, help="Save the first two rollouts of every task and prompt source as MP4s."),
) -> None:
    """The paper's evaluation protocol: Table I, partial success (Fig. 7), Table III.

    Fresh scenes and prompt videos (disjoint from training) for every task, --trials rollouts per cell; prints
    and saves the Table I layout (success per verb and overall), partial success per milestone (Fig. 7) and,
    for the transfer suite, the Table III layout.

    [b]Examples[/b]

      v2r eval --suite paper9 --prompts robot,human --trials 10 --workers 2

      v2r eval --checkpoint checkpoints/vid2robot-tiny --checkpoint checkpoints/bcz-tiny --suite transfer --json out/transfer.json

      v2r eval --suite no-prompt --trials 5
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from v2r.checkpoint import DEFAULT_CHECKPOINT, read_checkpoint_meta
    from v2r.errors import UserError
    from v2r.eval import bar_chart, plan_trials, print_tables, run_evaluation, write_report
    from v2r.train import resolve_device

    device = str(resolve_device(device, 0))  # before any rollout
    checkpoints = [str(c) for c in (checkpoint or [DEFAULT_CHECKPOINT])]
    sources = [s.strip() for s in prompts.split(",") if s.strip()]
    n = len(plan_trials(suite, sources, trials, seed, task))
    json_path = json_out or out / f"eval_{suite}.json"
    if json_path.is_dir() or json_path.suffix == ".png":  # found now, not after every rollout has run
        raise UserError(f"--json {json_path}: the report is a file, and its chart goes beside it as {json_path.with_suffix('.png').name}")
    for c in checkpoints:
        read_checkpoint_meta(c)  # a bad path fails before the progress bar starts
    # every finished trial goes here, so that an interrupted eval, rerun, runs only the rest
    progress_file = json_path.with_name(f".{json_path.stem}.progress.jsonl")
    if progress_file.is_file():
        console.print(f"found {progress_file}: an interrupted eval's finished trials, kept if it was this same evaluation", markup=False)
    columns = (TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console) as bar:
        job = bar.add_task(f"eval {suite}", total=n, rate="")
        done = {"ok": 0, "all": 0}

        def advance(records):
            done["all"] += len(records)
            done["ok"] += sum(r["success"] for r in records)
            bar.update(job, advance=1, rate=f"success so far {done['ok']}/{done['all']}")

        try:
            report = run_evaluation(checkpoints, suite=suite, sources=sources, trials=trials, seed=seed, tasks=task, workers=workers,
                                    max_steps=max_steps, precision=precision, decoding=decoding, terminate_after=terminate_after,
                                    video_dir=str(out / "videos") if videos else None, progress=advance, device=device, progress_file=progress_file)
        except KeyboardInterrupt:
            err_console.print(f"[yellow]interrupted[/] after {done['all']} rollouts: rerun the same command to continue "
                              f"(the finished trials are in {escape(str(progress_file))})")
            raise typer.Exit(code=130)
    print_tables(report, console)
    write_report(report, json_path)
    progress_file.unlink(missing_ok=True)
    chart = json_path.with_suffix(".png")
    bar_chart(report, chart)
    console.print(f"report: {json_path}; chart: {chart}" + (f"; videos: {out / 'videos'}" if videos else ""), markup=False)


@app.command()
@user_errors
def ablate(
    data: Path = typer.Option(..., "--data", help="Dataset directory written by `v2r collect`."),
    out: Path = typer.Option(Path("runs/ablate"), help="One training run per variant under OUT, plus the report."),
    no_aux: bool = typer.Option(False, "--no-aux", help="Add the variant with only the action loss."),
    no_tcc: bool = typer.Option(False, "--no-tcc", help="Add the variant without TCC."),
    no_vvcl: bool = typer.Option(False, "--no-vvcl", help="Add the variant without the video-video contrastive loss."),
    no_vtcl: bool = typer.Option(False, "--no-vtcl", help="Add the variant without the video-text contrastive loss."),
    steps: Optional[int] = typer.Option(None, help="Training steps of every variant (default: the preset's)."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Samples per step (default: the preset's)."),
    warmup_steps: Optional[int] = typer.Option(None, "--warmup-steps", help="Linear warmup steps (default: the preset's)."),
    mixture: Optional[str] = typer.Option(None, help="Pair-source weights, e.g. robot=0.6,hindsight=0.2,colocated=0.2 (default: 90/5/5)."),
    preset: str = typer.Option("tiny", help="Model preset."),
    trials: int = typer.Option(2, help="Rollouts per task and evaluator (the paper: 2)."),
    evaluators: int = typer.Option(3, help="Independent evaluation seeds (the paper: 3 people)."),
    prompts: str = typer.Option("human", help="Prompt sources, comma-separated."),
    seed: int = typer.Option(0, min=0, help="Training and evaluation seed."),
    workers: int = typer.Option(1, help="Parallel evaluation processes."),
    decoding: Optional[str] = typer.Option(None, help=DECODING_HELP),
    init_vit: Optional[Path] = typer.Option(None, "--init-vit", help="Start every variant's image encoder from these weights (e.g. `v2r pretrain`'s)."),
    state_frames: Optional[int] = typer.Option(None, "--state-frames", help="Robot frames every variant sees at each step, k (default: the preset's)."),
) -> None:
    """The auxiliary-loss ablation (paper Fig. 8): train variants, evaluate, compare.

    Trains the full model and each named variant with the same data, seed and budget, evaluates each on
    paper9, and compares success (mean ± std over evaluators).

    [b]Examples[/b]

      v2r ablate --data data/paper9 --no-aux --no-vtcl --steps 3000

      v2r ablate --data data/paper9 --no-tcc --no-vvcl --no-vtcl --no-aux --evaluators 3 --trials 2 --workers 2
    """
    from v2r.ablate import ablation_chart, evaluator_logs, print_ablation, run_ablation
    from v2r.eval import write_report

    variants = [name for name, on in (("no-aux", no_aux), ("no-tcc", no_tcc), ("no-vvcl", no_vvcl), ("no-vtcl", no_vtcl)) if on]
    if not variants:
        from v2r.errors import UserError

        raise UserError("name at least one variant to compare with the full model: --no-aux, --no-tcc, --no-vvcl, --no-vtcl")
    try:
        report = run_ablation(data, variants, out=out, steps=steps, trials=trials, evaluators=evaluators, preset=preset, batch_size=batch_size,
                              warmup_steps=warmup_steps, mixture=mixture, seed=seed, init_vit=init_vit, state_frames=state_frames,
                              prompts=tuple(s.strip() for s in prompts.split(",") if s.strip()), workers=workers, decoding=decoding, console=console)
    except KeyboardInterrupt:
        err_console.print("[yellow]interrupted[/]: rerun the same command to continue (every variant's training and "
                          "every finished evaluation trial are kept; ablate has no --resume)")
        raise typer.Exit(code=130)
    print_ablation(report, console)
    write_report(report, out / "ablation.json")
    ablation_chart(report, out / "ablation.png")
    for log in evaluator_logs(out, evaluators):
        log.unlink(missing_ok=True)
    console.print(f"report: {out / 'ablation.json'}; chart: {out / 'ablation.png'}", markup=False)


@app.command()
@user_errors
def serve(
    checkpoint: Optional[Path] = typer.Option(None, help="Checkpoint directory (default: the shipped Vid2Robot)."),
    host: str = typer.Option("127.0.0.1", help="Interface to listen on (0.0.0.0 for every interface)."),
    port: int = typer.Option(8000, min=0, max=65535, help="TCP port (0: one the OS picks)."),
    precision: str = typer.Option("auto", help="auto (bf16 for wide models, fp32 for narrow ones), fp32 or bf16."),
    decoding: Optional[str] = typer.Option(None, help=DECODING_HELP),
    terminate_after: int = typer.Option(1, "--terminate-after", help=TERMINATE_AFTER_HELP + " The hold replaces the first row of the reply's actions."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
) -> None:
    """Serve a policy to a robot client over a websocket (openpi's protocol).

    The client sends camera frames (and the prompt video once per episode) and gets action chunks back; see
    the README or v2r/serve.py for the keys.

    [b]Examples[/b]

      v2r serve --port 8000

      v2r serve --checkpoint runs/v2r/checkpoints/last --host 0.0.0.0 --precision bf16

      v2r serve --terminate-after 2      # a terminate counts when said at two steps running, as rollout/eval's option

    From Python: [i]from v2r.serve import PolicyClient; PolicyClient(port=8000).infer({"prompt": video, "image": frame})[/i]
    (openpi_client.websocket_client_policy.WebsocketClientPolicy works too).
    """
    import asyncio

    from v2r.checkpoint import DEFAULT_CHECKPOINT
    from v2r.errors import UserError
    from v2r.serve import PolicyRunner, PolicyServer
    from v2r.train import resolve_device

    device = str(resolve_device(device, 0))
    path = checkpoint or DEFAULT_CHECKPOINT
    runner = PolicyRunner.from_checkpoint(path, precision=precision, device=device, decoding=decoding, terminate_after=terminate_after)
    server = PolicyServer(runner, host, port, log=lambda msg: console.log(msg, markup=False, highlight=False))  # client text in it
    console.print(f"serving {path} ({runner.model.config.preset}, {type(runner.model).__name__}) on {device}; Ctrl-C stops", markup=False)
    try:
        asyncio.run(server.serve())
    except KeyboardInterrupt:
        console.print("stopped")
    except OSError as e:
        raise UserError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None


def main() -> None:  # pragma: no cover - console-script shim
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
