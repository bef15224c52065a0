import math

import torch

from v2r.losses import action_ce, expected_bin_error, siglip_loss, tcc_loss


def test_action_ce_matches_loop_and_ignores_padding():
    logits = torch.randn(3, 4, 11, 256)
    targets = torch.randint(0, 256, (3, 4, 11))
    mask = torch.tensor([[1, 1, 1, 1], [1, 1, 0, 0], [1, 0, 0, 0]], dtype=torch.bool)
    total, count = 0.0, 0
    for b in range(3):
        for h in range(4):
            if not mask[b, h]:
                continue
            for a in range(11):
                p = torch.softmax(logits[b, h, a], -1)
                total += -math.log(p[targets[b, h, a]].item())
                count += 1
    assert torch.allclose(action_ce(logits, targets, mask), torch.tensor(total / count), atol=1e-4)
    changed = logits.clone()
    changed[2, 3] = torch.randn(11, 256) * 10  # a padded step must not change the loss
    assert torch.allclose(action_ce(changed, targets, mask), action_ce(logits, targets, mask))


def test_expected_bin_error_measures_how_far_the_mean_bin_is():
    logits = torch.full((1, 2, 11, 256), -1e4)
    logits[0, 0, :, 10] = 0.0  # certain of bin 10
    logits[0, 1] = 0.0  # uniform: its mean is bin 127.5
    targets = torch.full((1, 2, 11), 12)
    both = expected_bin_error(logits, targets)
    assert both.shape == (11,) and torch.allclose(both, torch.full((11,), (2 + 115.5) / 2))
    first_only = expected_bin_error(logits, targets, torch.tensor([[True, False]]))
    assert torch.allclose(first_only, torch.full((11,), 2.0))


def siglip_reference(z1, z2, t, b):
    n = len(z1)
    total = 0.0
    for i in range(n):
        for j in range(n):
            y = 1.0 if i == j else -1.0
            logit = t * float(z1[i] @ z2[j]) + b
            total += math.log(1 / (1 + math.exp(-y * logit)))
    return -total / n


def test_siglip_matches_loop():
    z1 = torch.nn.functional.normalize(torch.randn(5, 8), dim=-1)
    z2 = torch.nn.functional.normalize(torch.randn(5, 8), dim=-1)
    assert abs(siglip_loss(z1, z2, 10.0, -10.0).item() - siglip_reference(z1, z2, 10.0, -10.0)) < 1e-4
    assert abs(siglip_loss(z1, z2, 3.0, 1.0).item() - siglip_reference(z1, z2, 3.0, 1.0)) < 1e-4


def test_siglip_counts_every_pairing_of_one_task_as_positive():
    from v2r.model.text import tokenize
    from v2r.model.vid2robot import same_instruction

    ids, mask = tokenize(["open drawer", "pick can", "open drawer", "pick can now"], vocab=1024, max_len=8)
    positives = same_instruction(ids, mask)
    assert positives.tolist() == [[True, False, True, False], [False, True, False, False],
                                  [True, False, True, False], [False, False, False, True]]
    z1, z2 = (torch.nn.functional.normalize(torch.randn(4, 8), dim=-1) for _ in range(2))
    labels = 2 * positives.float() - 1
    reference = -torch.nn.functional.logsigmoid(labels * (10.0 * z1 @ z2.T - 10.0)).sum() / 4
    assert torch.isclose(siglip_loss(z1, z2, 10.0, -10.0, positives), reference)
    # a batch with each task once is the paper's 2I − 1
    assert torch.equal(siglip_loss(z1, z2, 10.0, -10.0, torch.eye(4, dtype=torch.bool)), siglip_loss(z1, z2, 10.0, -10.0))


def test_siglip_prefers_matched_pairs():
    z = torch.nn.functional.normalize(torch.randn(6, 16), dim=-1)
    other = torch.nn.functional.normalize(torch.randn(6, 16), dim=-1)
    assert siglip_loss(z, z, 10.0, -5.0) < siglip_loss(z, other, 10.0, -5.0)


def tcc_reference(u, v):
    """Paper Eq. 1-3 with explicit loops over frames."""

    def one_way(a, c):
        t1 = len(a)
        errs = []
        for i in range(t1):
            d = torch.tensor([-float(((a[i] - c[k]) ** 2).sum()) for k in range(len(c))])
            alpha = torch.softmax(d, 0)
            soft = sum(alpha[k] * c[k] for k in range(len(c)))
            d2 = torch.tensor([-float(((soft - a[j]) ** 2).sum()) for j in range(t1)])
            beta = torch.softmax(d2, 0)
            mu = sum(beta[j] * j for j in range(t1))
            errs.append((mu - i) ** 2)
        return sum(errs) / t1

    return sum((one_way(u[b], v[b]) + one_way(v[b], u[b])) / 2 for b in range(len(u))) / len(u)


def test_tcc_matches_loop():
    u, v = torch.randn(2, 5, 3), torch.randn(2, 7, 3)
    assert abs(tcc_loss(u, v).item() - float(tcc_reference(u, v))) < 1e-4


def test_tcc_small_for_aligned_large_for_unrelated():
    t = torch.arange(8, dtype=torch.float32)
    track = torch.stack([t * 3.0, torch.zeros(8)], -1)[None]  # well-separated frames along a line
    aligned = tcc_loss(track, track + 0.01 * torch.randn_like(track))
    # unrelated: every frame of v at one point, so cycling back loses the frame index
    collapsed = tcc_loss(track, torch.zeros(1, 8, 2) + track.mean(1, keepdim=True))
    assert aligned < 1e-3
    assert collapsed > 1.0


def test_tcc_options_change_the_value_and_stay_finite():
    u, v = torch.randn(2, 6, 4), torch.randn(2, 6, 4)
    base = tcc_loss(u, v)
    for kw in (dict(temperature=0.1), dict(divide_by_dim=True), dict(normalize_indices=True), dict(variance_aware=True)):
        value = tcc_loss(u, v, **kw)
        assert torch.isfinite(value) and not torch.isclose(value, base)


def test_losses_finite_under_bf16_autocast():
    u = torch.randn(2, 6, 4, requires_grad=True)
    z1 = torch.nn.functional.normalize(torch.randn(4, 8), dim=-1)
    logits = torch.randn(2, 4, 11, 256, requires_grad=True)
    w = torch.nn.Linear(4, 4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        e = w(u)
        values = [tcc_loss(e, e.flip(1)), siglip_loss(z1, z1, 10.0, -10.0), action_ce(logits, torch.zeros(2, 4, 11, dtype=torch.long))]
    for value in values:
        assert torch.isfinite(value)
    sum(values).backward()
    assert torch.isfinite(u.grad).all()


def test_alignment_losses_keep_fp32_under_bf16_autocast():
    """Embeddings that share a large common part: bf16 products would cancel in ‖a‖² + ‖b‖² − 2a·b."""
    g = torch.Generator().manual_seed(0)
    offset = 3 * torch.randn(128, generator=g)
    u, v = torch.randn(2, 16, 128, generator=g) + offset, torch.randn(2, 16, 128, generator=g) + offset
    z1, z2 = (torch.nn.functional.normalize(torch.randn(8, 64, generator=g), dim=-1) for _ in range(2))
    exact = tcc_loss(u, v, normalize_indices=True), siglip_loss(z1, z2, 10.0, -10.0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under = tcc_loss(u, v, normalize_indices=True), siglip_loss(z1, z2, 10.0, -10.0)
    for a, b in zip(exact, under):
        assert b.dtype == torch.float32 and torch.allclose(a, b, rtol=1e-5), (a, b)
