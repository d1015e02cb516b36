"""What the training run's predicted-vs-real recording shows."""

import numpy as np

from gr2jax.train.plots import samples_to_show


def test_only_samples_with_a_real_target_frame_are_shown():
    # Newest step's target: samples 0 and 3 are within delta_t of their episode's end.
    mask = np.array([[1, 0], [1, 1], [1, 1], [1, 0], [0, 1], [1, 1], [1, 1]], bool)
    assert samples_to_show(mask).tolist() == [1, 2, 4, 5]
    assert samples_to_show(mask, n=2).tolist() == [1, 2]
    # No sample has one: the first ones, rather than nothing.
    assert samples_to_show(np.zeros((3, 2), bool)).tolist() == [0, 1, 2]
