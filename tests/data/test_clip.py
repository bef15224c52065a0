import numpy as np
import pytest

from v2r.data.clip import action_targets, clip_indices, sample_timesteps, state_window


@pytest.mark.parametrize("length", [1, 2, 5, 16, 17, 100])
def test_clip_has_first_and_last_sorted_and_fixed_size(length):
    rng = np.random.default_rng(length)
    for _ in range(20):
        idx = clip_indices(length, 16, rng)
        assert idx.shape == (16,) and idx.dtype == np.int64
        assert idx[0] == 0 and idx[-1] == length - 1
        assert np.all(np.diff(idx) >= 0)
        assert idx.min() >= 0 and idx.max() <= length - 1


def test_clip_of_a_long_video_has_distinct_random_frames():
    rng = np.random.default_rng(0)
    clips = [clip_indices(100, 16, rng) for _ in range(10)]
    assert all(len(np.unique(c)) == 16 for c in clips)
    assert len({tuple(c) for c in clips}) == 10  # random inner frames


def test_clip_of_a_short_video_uses_every_frame():
    idx = clip_indices(5, 16, np.random.default_rng(0))
    assert set(idx.tolist()) == {0, 1, 2, 3, 4}


def test_clip_without_rng_is_evenly_spaced():
    assert clip_indices(31, 4).tolist() == [0, 10, 20, 30]
    assert clip_indices(3, 4).tolist() == [0, 1, 1, 2]


def test_state_window_repeats_the_first_frame():
    assert state_window(0, 4).tolist() == [0, 0, 0, 0]
    assert state_window(2, 4).tolist() == [0, 0, 1, 2]
    assert state_window(9, 4).tolist() == [6, 7, 8, 9]


def test_state_window_past_the_end_repeats_the_last_frame():
    assert state_window(9, 4, 10).tolist() == [6, 7, 8, 9]  # the last step itself is unchanged
    assert state_window(11, 4, 10).tolist() == [8, 9, 9, 9]  # two hold steps: the arm stood still


def test_action_targets_pad_with_the_terminate_step_and_mask_it():
    actions = np.arange(5 * 11).reshape(5, 11)
    targets, mask = action_targets(actions, 3, 4)
    assert mask.tolist() == [True, True, False, False]
    assert (targets[:2] == actions[3:5]).all()
    assert (targets[2:] == actions[4]).all()  # the last (terminate) action repeated
    targets, mask = action_targets(actions, 0, 4)
    assert mask.all() and (targets == actions[:4]).all()


def test_action_targets_of_a_hold_step_are_the_last_steps():
    actions = np.arange(5 * 11).reshape(5, 11)
    for t in (5, 6):
        targets, mask = action_targets(actions, t, 4)
        assert mask.tolist() == [True, False, False, False] and (targets == actions[4]).all()


def test_timesteps_are_distinct_when_the_episode_is_long_enough():
    rng = np.random.default_rng(0)
    assert len(set(sample_timesteps(10, 4, rng).tolist())) == 4
    short = sample_timesteps(2, 4, rng)
    assert short.shape == (4,) and set(short.tolist()) <= {0, 1}


def test_final_step_fraction_oversamples_the_terminate_step():
    uniform = sample_timesteps(40, 4, np.random.default_rng(3))
    assert np.array_equal(sample_timesteps(40, 4, np.random.default_rng(3), 0.0), uniform)  # 0 changes nothing
    rng = np.random.default_rng(0)
    draws = np.concatenate([sample_timesteps(40, 4, rng, 0.25) for _ in range(2000)])
    share = np.mean(draws == 39)
    assert 0.25 < share < 0.30  # 0.25 chosen + the uniform 1/40 of the rest
    assert draws.min() >= 0 and draws.max() == 39


def test_final_hold_steps_spread_the_final_draws_past_the_end():
    rng = np.random.default_rng(0)
    draws = np.concatenate([sample_timesteps(40, 4, rng, 0.3, final_hold_steps=2) for _ in range(3000)])
    final = draws[draws >= 39]
    assert draws.min() >= 0 and draws.max() == 41
    shares = [np.mean(final == t) for t in (39, 40, 41)]
    assert all(0.28 < share < 0.42 for share in shares)  # uniform over the last step and two hold steps
    assert 0.30 < len(final) / len(draws) < 0.34  # 0.3 + the uniform 1/40 of the rest
