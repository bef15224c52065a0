import copy

import pytest
import torch

from model_utils import MICRO, synthetic_batch
from v2r.actions import ActionSpace
from v2r.config import PAPER, TINY
from v2r.info import model_info
from v2r.model.vid2robot import Vid2Robot


def make_model(config=MICRO):
    return Vid2Robot(config, ActionSpace(bins=config.model.action_bins))


def test_paper_shapes_match_table_iv():
    info = model_info("paper")
    assert info["shapes"] == {
        "image_encoder": [16, 196, 768],
        "prompt_resampler": [64, 768],
        "state_resampler": [64, 768],
        "state_prompt_encoder": [64, 768],
        "action_decoder": [44, 768],
        "action_head": [4, 11, 256],
    }
    assert info["attention"]["video_tokens"] == 4704  # §III-C: 8×196 + 16×196
    assert info["attention"]["full_self_attention_entries"] == 4704**2
    assert info["attention"]["resampler_cross_attention_entries"] == 8 * 196 * 64 + 16 * 196 * 64
    assert 80e6 < info["params"]["image_encoder"] < 90e6  # ViT-B/16 is 86M with its classifier


def test_tiny_shapes():
    m = TINY.model
    info = model_info("tiny")
    n = (m.image_size // m.patch_size) ** 2
    assert info["shapes"]["image_encoder"] == [m.prompt_frames, n, m.width]
    assert info["shapes"]["action_head"] == [m.horizon, 11, 256]
    assert info["params"]["total"] < 10e6


def test_paper_forward_on_meta_device():
    with torch.device("meta"):
        model = Vid2Robot(PAPER, ActionSpace())
        batch = synthetic_batch(PAPER.replace(model={}), pairs=2, samples=1)
    batch = {k: v.to("meta") for k, v in batch.items()}
    with torch.device("meta"):
        loss, metrics = model(batch)
    assert loss.shape == () and "loss_vtcl" in metrics


def test_forward_reports_every_enabled_loss():
    loss, metrics = make_model()(synthetic_batch(MICRO))
    assert {"loss", "loss_ce", "loss_tcc", "loss_vvcl", "loss_vtcl", "action_accuracy", "accuracy/mode"} <= set(metrics)
    mean = (metrics["loss_ce"] + metrics["loss_tcc"] + metrics["loss_vvcl"] + metrics["loss_vtcl"]) / 4
    assert torch.allclose(loss, mean)


def test_gradients_reach_every_parameter():
    model = make_model()
    loss, _ = model(synthetic_batch(MICRO))
    loss.backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert dead == []


def test_frozen_text_tower_gives_fixed_separated_targets():
    from v2r.model.text import FrozenTextEmbedding, tokenize

    config = MICRO.replace(model={"text_tower": "frozen"})
    model = make_model(config)
    assert isinstance(model.text_encoder, FrozenTextEmbedding) and not list(model.text_encoder.parameters())
    assert torch.equal(model.text_encoder.table, make_model(config).text_encoder.table)  # the same for every seed
    m = config.model
    ids, mask = tokenize(["open middle drawer", "pick coke can", "open middle drawer"], vocab=m.text_vocab, max_len=m.text_len)
    e = torch.nn.functional.normalize(model.text_encoder(ids, mask), dim=-1)
    assert torch.allclose(e[0], e[2]) and (e[0] @ e[1]).abs() < 0.5  # no shared word: nearly orthogonal
    loss, metrics = model(synthetic_batch(config))
    loss.backward()
    assert "loss_vtcl" in metrics and model.vtcl_pool.out.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="text_tower"):
        make_model(MICRO.replace(model={"text_tower": "pretrained"}))


def test_no_aux_leaves_aux_heads_untouched():
    config = MICRO.replace(losses=dict(tcc=False, vvcl=False, vtcl=False))
    model = make_model(config)
    loss, metrics = model(synthetic_batch(config))
    loss.backward()
    assert set(k for k in metrics if k.startswith("loss_")) == {"loss_ce"}
    assert all(p.grad is None for p in model.aux_parameters())
    aux_ids = {id(p) for p in model.aux_parameters()}
    assert all(p.grad is not None for p in model.parameters() if id(p) not in aux_ids)


@pytest.mark.parametrize("switch", ["tcc", "vvcl", "vtcl"])
def test_each_switch_removes_its_term(switch):
    config = MICRO.replace(losses={switch: False})
    _, metrics = make_model(config)(synthetic_batch(config))
    assert f"loss_{switch}" not in metrics and len([k for k in metrics if k.startswith("loss_")]) == 3


def test_finite_under_bf16_autocast():
    model = make_model()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, metrics = model(synthetic_batch(MICRO))
    loss.backward()
    assert all(torch.isfinite(v).all() for v in metrics.values())
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_overfits_one_batch():
    model = make_model()
    batch = synthetic_batch(MICRO, pairs=2, samples=2)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    history = []
    for _ in range(150):
        loss, metrics = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(metrics)
    first, last = history[0], history[-1]
    assert last["loss_ce"].item() < 0.1 * first["loss_ce"].item()
    assert last["action_accuracy"].item() > 0.9
    assert last["motion_error/position_mm"].item() < 0.1 * first["motion_error/position_mm"].item()


def test_cached_control_step_matches_uncached():
    model = make_model().eval()
    model.decoding = "expectation"  # the newest chunk alone, as predict decodes; the ensemble mixes in older ones
    m = MICRO.model
    g = torch.Generator().manual_seed(1)
    prompt = torch.randint(0, 256, (m.prompt_frames, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    frames = torch.randint(0, 256, (6, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    model.reset()
    model.set_prompt(prompt)
    for t in range(len(frames)):
        cached = model.select_action(frames[t])
        window = torch.stack([frames[max(i, 0)] for i in range(t - m.state_frames + 1, t + 1)])
        uncached = model.predict(prompt, window)
        assert torch.equal(cached["bins"], uncached["bins"])
        assert cached["actions"].shape == (m.horizon, 11)


def test_select_action_needs_a_prompt():
    model = make_model().eval()
    with pytest.raises(RuntimeError, match="set_prompt"):
        model.select_action(torch.zeros(32, 32, 3, dtype=torch.uint8))


def test_wrong_image_size_is_a_clear_error():
    with pytest.raises(ValueError, match=r"\(\.\.\., 32, 32, 3\)"):
        make_model().encode_images(torch.zeros(2, 64, 64, 3, dtype=torch.uint8))


@pytest.mark.parametrize("native", [True, False])
def test_auto_inference_precision_is_bf16_only_for_wide_models_where_bf16_is_native(monkeypatch, native):
    import v2r.train
    from v2r.rollout import prepare_for_inference

    monkeypatch.setattr(v2r.train, "native_bf16", lambda device: native)
    wide = Vid2Robot(MICRO.replace(model=dict(width=384)), ActionSpace(bins=MICRO.model.action_bins))
    assert prepare_for_inference(wide, "auto", pack=False)[1] == ("bf16" if native else "fp32")
    assert prepare_for_inference(make_model(), "auto", pack=False)[1] == "fp32"  # narrow: fp32 either way


def test_bf16_weights_for_inference():
    from v2r.rollout import PackedLinear, prepare_for_inference

    model = make_model()
    packs = PackedLinear.available(model)  # oneDNN packs bf16 weights only on CPUs where it runs bf16
    plain, _ = prepare_for_inference(copy.deepcopy(model), "bf16", pack=False)
    model, precision = prepare_for_inference(model, "bf16")
    assert precision == "bf16" and model.image_encoder.pos_embed.dtype == torch.bfloat16
    if packs:
        assert isinstance(model.action_head, PackedLinear) and not any(type(x) is torch.nn.Linear for x in model.modules())
    else:  # plain bf16 linear layers instead
        assert not any(isinstance(x, PackedLinear) for x in model.modules())
    m = MICRO.model
    g = torch.Generator().manual_seed(2)
    prompt = torch.randint(0, 256, (m.prompt_frames, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    frames = torch.randint(0, 256, (3, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    packed_episode, plain_episode = model.start_episode(prompt), plain.start_episode(prompt)
    torch.testing.assert_close(packed_episode.z_prompt, plain_episode.z_prompt, rtol=0, atol=0.05)
    for frame in frames:  # packing reorders the weights, not the arithmetic: the same actions
        out = model.act(packed_episode, frame)
        assert torch.equal(out["bins"], plain.act(plain_episode, frame)["bins"])
    assert out["bins"].shape == (m.horizon, 11) and out["actions"].dtype == torch.float32


def test_decoding_is_chosen_at_inference_time():
    from v2r.actions import decode_logits
    from v2r.errors import UserError
    from v2r.rollout import prepare_for_inference

    m = MICRO.model
    g = torch.Generator().manual_seed(4)
    prompt = torch.randint(0, 256, (m.prompt_frames, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    state = torch.randint(0, 256, (m.state_frames, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    model = make_model()
    assert model.decoding == "ensemble"
    model, _ = prepare_for_inference(model, "fp32", decoding="argmax")
    out = model.predict(prompt, state)
    assert torch.equal(out["actions"], model.action_space.from_bins(out["bins"]))
    model.decoding = "expectation"
    logits = model.action_logits(model.encode_images(state[None]), model.prompt_resampler(model.encode_images(prompt[None])))[0]
    torch.testing.assert_close(model.predict(prompt, state)["actions"], decode_logits(logits, model.action_space)["actions"])
    with pytest.raises(UserError, match="--decoding"):
        prepare_for_inference(make_model(), "fp32", decoding="median")


def test_ensemble_decoding_mixes_the_last_chunks_of_its_own_episode():
    from v2r.actions import decode_logits, ensemble_chunks

    m = MICRO.model
    g = torch.Generator().manual_seed(5)
    prompt = torch.randint(0, 256, (m.prompt_frames, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    frames = torch.randint(0, 256, (6, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    model = make_model().eval()
    z_prompt = model.prompt_resampler(model.encode_images(prompt[None]))
    episode, chunks = model.start_episode(prompt), []
    for t in range(len(frames)):
        window = torch.stack([frames[max(i, 0)] for i in range(t - m.state_frames + 1, t + 1)])
        logits = model.action_logits(model.encode_images(window[None]), z_prompt)[0]
        chunks.append(logits.softmax(-1))
        model.decoding = "ensemble"
        out = model.act(episode, frames[t])
        expected = decode_logits(ensemble_chunks(chunks[-m.horizon:]).log(), model.action_space, "expectation")
        torch.testing.assert_close(out["actions"], expected["actions"])
        model.decoding = "expectation"
        alone = decode_logits(logits, model.action_space)
        if t == 0:  # one chunk: the same as expectation
            torch.testing.assert_close(out["actions"], alone["actions"])
    assert not torch.allclose(out["actions"], alone["actions"])
    assert len(episode.chunks) == m.horizon and not model.start_episode(prompt).chunks  # a new episode starts afresh


def test_position_and_time_embeddings_start_from_sine_cosine_tables():
    from v2r.model.layers import sincos_2d, sincos_embedding

    table = sincos_2d(4, 16)
    assert table.shape == (16, 16) and table.abs().max() <= 1.0
    assert len({tuple(row.tolist()) for row in table}) == 16  # every patch has its own code
    assert torch.equal(table[1, :8], table[2, :8]) and not torch.equal(table[1, 8:], table[2, 8:])  # row half, column half
    model = make_model()
    assert torch.equal(model.image_encoder.pos_embed[0, 1:], sincos_2d(model.image_encoder.grid, MICRO.model.width))
    time = model.state_resampler.time_embed[:, 0]
    assert torch.equal(time, sincos_embedding(torch.arange(MICRO.model.state_frames), MICRO.model.width))
    # strong enough to matter next to a LayerNorm'd token (rms 1), unlike the N(0, 0.02²) it replaces
    assert (time[1:] - time[:-1]).pow(2).mean().sqrt() > 0.1


def test_only_the_mode_of_a_terminate_target_is_learned():
    """A terminate action moves nothing, so its motion and gripper bins must not be targets; other steps' are."""
    model = make_model().eval()
    batch = synthetic_batch(MICRO, pairs=2, samples=2)
    batch["actions"][..., 0] = model.terminate_bin + 100  # every target's mode is another one ...
    batch["actions"][1, 1, 0, 0] = model.terminate_bin  # ... but one: terminate, at one sample's first horizon step
    base = model(batch)[1]["loss_ce"]
    moved = copy.deepcopy(batch)
    moved["actions"][1, 1, 0, 1:] = (moved["actions"][1, 1, 0, 1:] + 97) % MICRO.model.action_bins
    assert torch.allclose(model(moved)[1]["loss_ce"], base)  # the terminate step's other targets do not count
    moved = copy.deepcopy(batch)
    moved["actions"][1, 1, 1, 1:] = (moved["actions"][1, 1, 1, 1:] + 97) % MICRO.model.action_bins
    assert not torch.allclose(model(moved)[1]["loss_ce"], base)  # an arm step's do
    moved = copy.deepcopy(batch)
    moved["actions"][1, 1, 0, 0] = model.terminate_bin + 1
    assert not torch.allclose(model(moved)[1]["loss_ce"], base)  # and the terminate mode itself does


def test_terminate_weight_weighs_the_terminate_mode_target_in_the_average():
    model = make_model().eval()
    batch = synthetic_batch(MICRO, pairs=2, samples=2)
    batch["actions"][..., 0] = model.terminate_bin + 100
    batch["actions"][1, 1, 0, 0] = model.terminate_bin

    def ce(weight: float) -> torch.Tensor:
        weighted = make_model(MICRO.replace(losses={"terminate_weight": weight})).eval()
        weighted.load_state_dict(model.state_dict())
        return weighted(batch)[1]["loss_ce"].double()

    targets = batch["actions"].flatten(0, 1)
    others = int((batch["action_mask"].flatten(0, 1)[..., None] & model.executed(targets)).sum()) - 1
    l0, l1, l3 = ce(0.0), ce(1.0), ce(3.0)
    nll = l1 * (others + 1) - others * l0  # the terminate target's own cross-entropy
    assert not torch.isclose(l0, l1) and nll > 0.1
    assert torch.isclose(l3, (others * l0 + 3 * nll) / (others + 3), rtol=1e-4)


def test_frames_reach_the_conv_stem_contiguous_in_training_and_as_permuted_in_rollouts():
    """Training takes the contiguous layout (torch's CPU GroupNorm backward is slow on channels-last), rollouts
    the permuted one; the values are the same."""
    from v2r.model.layers import images_from_frames

    frames = torch.randint(0, 256, (2, 3, 8, 8, 3), dtype=torch.uint8)
    training = images_from_frames(frames, 8)
    with torch.no_grad():
        rollout = images_from_frames(frames, 8)
    assert training.shape == rollout.shape == (6, 3, 8, 8)
    assert training.is_contiguous() and not rollout.is_contiguous()
    assert torch.equal(training, rollout) and training.min() >= -1 and training.max() <= 1


@pytest.mark.parametrize("masked", [False, True])
def test_bf16_training_attention_matches_the_fused_kernel(masked):
    """Training in bf16 writes attention out (torch's fused CPU kernels are slow there); its values and gradients
    are the fused fp32 kernel's up to bf16 rounding, with the padded keys left out."""
    import torch.nn.functional as F

    from v2r.model.layers import attend

    g = torch.Generator().manual_seed(0)
    q = torch.randn(3, 2, 5, 8, generator=g)
    k, v = (torch.randn(3, 2, 7, 8, generator=g) for _ in range(2))
    pad = torch.tensor([[False] * 7, [False] * 4 + [True] * 3, [True] + [False] * 6]) if masked else None
    out = torch.randn(3, 2, 5, 8, generator=g)

    def grads(fn, dtype):
        leaves = [t.clone().requires_grad_() for t in (q, k, v)]
        y = fn(*(t.to(dtype) for t in leaves))
        (y.float() * out).sum().backward()
        return [y.float()] + [t.grad for t in leaves]

    mask = None if pad is None else ~pad[:, None, None, :]
    fused = grads(lambda *t: F.scaled_dot_product_attention(*t, attn_mask=mask), torch.float32)
    written = grads(lambda *t: attend(*t, key_padding_mask=pad), torch.bfloat16)
    for a, b in zip(fused, written):
        assert torch.allclose(a, b, atol=0.05, rtol=0.05), (a - b).abs().max()
    if masked:  # a padded key gets no gradient
        assert written[2][1, :, 4:].abs().max() == 0 and written[3][2, :, 0].abs().max() == 0
