import numpy as np
import pytest
import torch

from v2r.actions import ACTION_DIM, ActionSpace, Mode, make_action


def test_round_trip_within_half_a_bin():
    space = ActionSpace()
    rng = np.random.default_rng(0)
    lo, hi = np.array(space.low), np.array(space.high)
    x = lo + rng.random((1000, ACTION_DIM)) * (hi - lo)
    x[:, 0] = rng.integers(0, 4, 1000)
    x[0] = lo
    x[1] = hi
    bins, clipped = space.to_bins(x)
    assert clipped == 0
    assert bins.min() >= 0 and bins.max() <= space.bins - 1
    back = space.from_bins(bins)
    err = np.abs(back[:, 1:] - x[:, 1:])
    assert np.all(err <= space.bin_width[1:] / 2 + 1e-6)
    assert np.array_equal(back[:, 0], x[:, 0])  # modes come back exactly


def test_out_of_range_clips_and_counts():
    space = ActionSpace()
    a = make_action(Mode.ARM, delta_pos=(0.5, -0.5, 0.0), closedness=2.0)
    bins, clipped = space.to_bins(a)
    assert clipped == 3
    assert bins[1] == space.bins - 1 and bins[2] == 0 and bins[7] == space.bins - 1


def test_torch_in_torch_out():
    space = ActionSpace()
    a = torch.tensor(np.stack([make_action(Mode.TERMINATE), make_action(Mode.ARM, delta_pos=(0.01, 0, 0))]))
    bins, _ = space.to_bins(a)
    assert isinstance(bins, torch.Tensor) and bins.dtype == torch.int64
    back = space.from_bins(bins)
    assert isinstance(back, torch.Tensor)
    assert back[0, 0] == Mode.TERMINATE and back[1, 0] == Mode.ARM


def test_ranges_are_data():
    space = ActionSpace(low=(0.0,) + (-1.0,) * 10, high=(3.0,) + (1.0,) * 10, bins=16)
    assert ActionSpace.from_dict(space.to_dict()) == space
    with pytest.raises(ValueError):
        ActionSpace(low=(0.0,) * 11, high=(0.0,) * 11)
    with pytest.raises(ValueError):
        ActionSpace().to_bins(np.zeros(7))


def _loop_expectation(logits: torch.Tensor, space: ActionSpace) -> np.ndarray:
    """Slow reference: Σ_k p_k · centre_k per dimension, argmax for mode and closedness."""
    p = logits.double().softmax(-1).numpy()
    out = np.zeros(logits.shape[:-1])
    for idx in np.ndindex(*logits.shape[:-2]):
        for a in range(ACTION_DIM):
            if a in (0, 7):
                out[idx + (a,)] = space.from_bins(np.eye(ACTION_DIM, dtype=np.int64)[a] * int(np.argmax(p[idx + (a,)])))[a]
                continue
            lo, hi = space.low[a], space.high[a]
            out[idx + (a,)] = sum(p[idx + (a, k)] * (lo + (k + 0.5) / space.bins * (hi - lo)) for k in range(space.bins))
    return out


def test_expectation_decoding_matches_a_loop_and_argmax_gives_bin_centres():
    from v2r.actions import decode_logits

    space = ActionSpace(bins=16)
    logits = torch.randn(2, 3, ACTION_DIM, 16, generator=torch.Generator().manual_seed(0)) * 2
    out = decode_logits(logits, space, "expectation")
    np.testing.assert_allclose(out["actions"].numpy(), _loop_expectation(logits, space), atol=1e-5)
    plain = decode_logits(logits, space, "argmax")
    assert torch.equal(plain["bins"], logits.argmax(-1)) and torch.equal(out["bins"], plain["bins"])
    assert torch.equal(plain["actions"], space.from_bins(logits.argmax(-1)))
    with pytest.raises(ValueError, match="decoding"):
        decode_logits(logits, space, "mode")


def test_an_unsure_policy_moves_under_expectation_and_stands_still_under_argmax():
    # The failure argmax decoding showed: "no motion" is the single most likely bin, but most of the mass says +x.
    from v2r.actions import decode_logits

    space = ActionSpace()
    p = torch.full((ACTION_DIM, space.bins), 1e-6)
    p[:, 128] = 0.3  # no motion (every dimension, so mode and closedness have a clear argmax too)
    p[1, 200:240] = 0.7 / 40  # gx: +2.8 … +4.4 cm, each bin less likely than "no motion"
    out = {d: decode_logits(p.log(), space, d)["actions"] for d in ("argmax", "expectation")}
    assert abs(out["argmax"][1]) < space.bin_width[1]
    assert 0.02 < out["expectation"][1] < 0.04
    assert out["expectation"][7] == out["argmax"][7] and out["expectation"][0] == out["argmax"][0]


def test_the_ensemble_of_chunks_averages_what_each_chunk_predicted_for_the_same_step():
    from v2r.actions import ensemble_chunks

    g = torch.Generator().manual_seed(3)
    chunks = [torch.rand(4, ACTION_DIM, 8, generator=g).softmax(-1) for _ in range(5)]
    for n in (1, 2, 4):  # fewer chunks than the horizon at an episode's start
        out = ensemble_chunks(chunks[:n])
        newest = chunks[n - 1]
        for j in range(4):
            # the chunk of `age` steps ago predicted this step's j-th successor at its row age + j
            expected = torch.stack([chunks[n - 1 - age][age + j] for age in range(n) if age + j < 4]).mean(0)
            torch.testing.assert_close(out[j], expected)
        torch.testing.assert_close(out[3], newest[3])  # only the newest chunk reaches that far
        torch.testing.assert_close(out.sum(-1), torch.ones(4, ACTION_DIM))
    assert not torch.allclose(ensemble_chunks(chunks[:4])[0], chunks[3][0])
