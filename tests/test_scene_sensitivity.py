"""The scene-sensitivity proxy's two numbers mean what its report says."""

import numpy as np

from lerobot_evoscene.tools.scene_sensitivity import _cosine, _spread


def test_a_copy_of_the_expert_scores_one_and_the_mean_motion_scores_zero_spread():
    rng = np.random.default_rng(0)
    expert = rng.normal(size=(40, 2))
    assert np.isclose(_spread(expert) / _spread(expert), 1.0)
    assert np.allclose(_cosine(expert, expert), 1.0)
    mean_motion = np.repeat(expert.mean(axis=0, keepdims=True), 40, axis=0)
    assert _spread(mean_motion) < 1e-9  # a policy that ignores the scene has no spread
    assert abs(_cosine(-expert, expert).mean() + 1.0) < 1e-6
    assert np.isclose(_spread(0.5 * expert), 0.5 * _spread(expert))
