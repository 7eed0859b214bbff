"""The cue probe's held-out accuracy: it names a cue the states hold, and guesses one they do not."""

import numpy as np

from lerobot_evoscene.tools.cue_probe import held_out_accuracy


def test_probe_reads_a_cue_the_states_hold_and_not_one_they_lack():
    rng = np.random.default_rng(0)
    labels = np.array(["left", "right"] * 40)
    x = rng.normal(size=(80, 512))
    direction = rng.normal(size=512)
    direction /= np.linalg.norm(direction)
    # The cue along one direction of the state, spread over its values as a network's features are.
    held = x + np.where(labels == "left", 4.0, -4.0)[:, None] * direction
    assert held_out_accuracy(held, labels) >= 0.95
    assert held_out_accuracy(x, labels) <= 0.7  # independent of the cue: near the 50% of guessing


def test_probe_names_one_of_three_cues():
    rng = np.random.default_rng(1)
    labels = np.array(["red", "green", "blue"] * 30)
    x = rng.normal(size=(90, 32))
    for i, c in enumerate(("red", "green", "blue")):
        x[labels == c, i] += 4.0
    assert held_out_accuracy(x, labels) >= 0.9


def test_majority_rate_is_what_reading_nothing_scores():
    from lerobot_evoscene.tools.cue_probe import majority_pc

    assert majority_pc(["red", "red", "blue", "green"]) == 50.0
    assert majority_pc(np.array(["left"] * 3)) == 100.0
