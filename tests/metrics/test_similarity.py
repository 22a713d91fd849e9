import numpy as np
import pytest

from rsp_rllib.metrics import observation_similarity, rsa


def test_rsa_values():
    actions = np.array([[1, 1, 1], [0, 1, 2], [2, 2, 0], [4, 3, 4]])
    np.testing.assert_allclose(rsa(actions), [1.0, 1 / 3, 2 / 3, 2 / 3])
    assert rsa(np.array([3, 3])) == 1.0


def test_rsa_takes_one_of_n_values():
    rng = np.random.default_rng(0)
    n = 5
    vals = rsa(rng.integers(0, 4, size=(1000, n)))
    assert set(np.round(vals * n).astype(int)) <= set(range(1, n + 1))


def test_rsa_excludes_dead_agents():
    actions = np.array([[0, 0, 1, 1], [2, 2, 2, 0]])
    alive = np.array([[True, True, True, False], [False, False, False, False]])
    out = rsa(actions, alive)
    assert out[0] == pytest.approx(2 / 3)
    assert np.isnan(out[1])


def test_rsa_rejects_bad_input():
    with pytest.raises(ValueError, match="integers"):
        rsa(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"expected actions \[T, n\]"):
        rsa(np.zeros((2, 3, 4), dtype=int))


def test_os_is_mean_population_std():
    obs = np.array(
        [[[0.0, 1.0], [2.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]]]
    )  # [T=2, n=2, L=2]
    np.testing.assert_allclose(observation_similarity(obs), [0.5, 0.0])
    assert observation_similarity(obs[0]) == pytest.approx(0.5)


def test_os_alive_mask_ignores_dead_agents():
    obs = np.array([[[0.0], [2.0], [100.0]]])
    alive = np.array([[True, True, False]])
    np.testing.assert_allclose(observation_similarity(obs, alive), [1.0])
