"""`v2r ablate`: variants trained with the same budget, evaluated on the same scenes, summarised."""

import sys
from pathlib import Path

import pytest
from rich.console import Console

sys.path.insert(0, str(Path(__file__).parent / "data"))
from model_utils import MICRO  # noqa: E402
from synthetic import make_dataset  # noqa: E402
from v2r.ablate import ablation_chart, evaluator_std, print_ablation, run_ablation  # noqa: E402
from v2r.checkpoint import read_checkpoint_meta  # noqa: E402
from v2r.errors import UserError  # noqa: E402


def test_ablation_trains_each_variant_and_compares_them(tmp_path):
    data = make_dataset(tmp_path / "data", tasks=("open middle drawer", "pick coke can"), robots_per_task=3, hindsight_per_task=1, colocated_per_task=1)
    config = MICRO.replace(train=dict(batch_size=4, timesteps_per_pair=2, warmup_steps=1, log_every=1, val_every=1000, checkpoint_every=1000))
    from safetensors.torch import save_file

    from v2r.model.vit import image_encoder

    vit = tmp_path / "vit.safetensors"
    save_file({k: v.contiguous() for k, v in image_encoder(config.model).state_dict().items()}, str(vit))
    report = run_ablation(data, ["no-aux"], out=tmp_path / "abl", steps=2, trials=1, evaluators=2, config=config,
                          warmup_steps=3, mixture="robot=1", tasks=["open middle drawer"], max_steps=2, init_vit=vit,
                          state_frames=2, console=Console(quiet=True))
    rows = {r["variant"]: r for r in report["variants"]}
    assert report["protocol"]["state_frames"] == 2
    assert set(rows) == {"full", "no-aux"} and rows["no-aux"]["losses_off"] == ["tcc", "vvcl", "vtcl"]
    assert all(len(r["per_evaluator"]) == 2 and 0 <= r["mean"] <= 1 for r in rows.values())
    for name in ("full", "no-aux"):
        assert (tmp_path / "abl" / name / "checkpoints" / "last" / "model.safetensors").is_file()
        meta = read_checkpoint_meta(tmp_path / "abl" / name / "checkpoints" / "last")
        trained = meta["config"]["train"]  # every variant gets the options
        assert trained["warmup_steps"] == 3 and trained["mixture"] == [["robot", 1.0]]
        assert meta["config"]["model"]["state_frames"] == 2 and meta["init_vit"]["path"] == str(vit.resolve())
    # rerunning resumes: nothing is retrained, the report is rebuilt
    again = run_ablation(data, ["no-aux"], out=tmp_path / "abl", steps=2, trials=1, evaluators=2, config=config,
                         warmup_steps=3, mixture="robot=1", tasks=["open middle drawer"], max_steps=2, state_frames=2,
                         console=Console(quiet=True))
    assert [r["per_evaluator"] for r in again["variants"]] == [r["per_evaluator"] for r in report["variants"]]
    assert sorted(p.name for p in (tmp_path / "abl").glob(".evaluator*")) == [".evaluator0.progress.jsonl", ".evaluator1.progress.jsonl"]
    # the report says what the checkpoints were trained with, not what the rerun's options omit
    assert again["protocol"]["init_vit"] == report["protocol"]["init_vit"] == meta["init_vit"]
    assert again["protocol"]["steps"] == 2 and again["protocol"]["warmup_steps"] == 3
    # a new variant at another budget is refused, not compared with the old full run
    with pytest.raises(UserError, match=r"no-tcc was trained unlike .*full in step, train"):
        run_ablation(data, ["no-tcc"], out=tmp_path / "abl", steps=1, trials=1, evaluators=1, config=config,
                     warmup_steps=3, mixture="robot=1", tasks=["open middle drawer"], max_steps=2, state_frames=2, init_vit=vit,
                     console=Console(quiet=True))
    console = Console(record=True, width=160)
    print_ablation(report, console)
    text = console.export_text()
    assert "no-aux" in text and "±" in text
    ablation_chart(report, tmp_path / "abl.png")
    assert (tmp_path / "abl.png").stat().st_size > 1000


def test_spread_over_evaluators_is_the_sample_std():
    # the shipped full model's three evaluators: the population std (ddof 0) would read 7.9 points
    assert evaluator_std([1 / 6, 2 / 6, 1 / 6]) == pytest.approx(0.0962, abs=1e-4)
    assert evaluator_std([0.5]) == 0.0


def test_unknown_variant():
    with pytest.raises(UserError, match="unknown variant"):
        run_ablation(Path("."), ["no-everything"], out=Path("x"), steps=1, trials=1)


@pytest.mark.parametrize("options, message", [
    (dict(prompts=("robto",)), "unknown prompt source robto"),
    (dict(prompts=()), "no prompt source"),
    (dict(trials=0), "--trials must be ≥ 1"),
    (dict(decoding="argmx"), "argmx"),
])
def test_evaluation_options_fail_before_any_training(tmp_path, options, message):
    with pytest.raises(UserError, match=message):
        run_ablation(tmp_path / "no-data", ["no-aux"], out=tmp_path / "abl", steps=1, **{"trials": 1, **options})
    assert not (tmp_path / "abl").exists()


def test_a_path_without_a_dataset_fails_before_any_variant_starts(tmp_path):
    console = Console(record=True, width=100)
    with pytest.raises(UserError, match="not a v2r dataset"):
        run_ablation(tmp_path / "no-data", ["no-aux"], out=tmp_path / "abl", steps=1, trials=1, console=console)
    assert console.export_text() == "" and not (tmp_path / "abl").exists()
