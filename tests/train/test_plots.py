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


def test_the_strip_titles_every_column_and_keeps_every_frame():
    from gr2jax.train.plots import LABEL_HEIGHT, STRIP_SCALE, labelled_strip

    frames = [[np.full((8, 8, 3), 10 * (2 * r + c), np.uint8) for c in range(2)] for r in range(3)]
    img = labelled_strip(frames, ["static real", "static predicted"], ["a", "b", "c"])
    t = 8 * STRIP_SCALE
    assert img.shape == (LABEL_HEIGHT + 3 * t, 70 + 2 * t + 2, 3)
    assert (img[:LABEL_HEIGHT] < 128).any()  # the titles are drawn
    for r in range(3):
        for c in range(2):
            y, x = LABEL_HEIGHT + r * t, 70 + c * (t + 2)
            assert (img[y : y + t, x : x + t] == 10 * (2 * r + c)).all()
