"""rtctl.control.dnbs.honn: term sets and the HONN regressor S(z) (eqs. 3-4)."""
import numpy as np
import pytest

from rtctl.control.dnbs.honn import TERM_SETS, honn_features, honn_output, term_set

from dnbs_reference import honn_regressor


def features(z, scale, E):
    S = np.zeros(E.shape[0])
    honn_features(np.asarray(z, float), np.asarray(scale, float), E, np.zeros(E.shape[1]), S)
    return S


@pytest.mark.parametrize("name, n_inputs, n_terms", [
    ("degree1", 2, 3), ("degree1", 3, 4), ("degree2", 2, 6), ("degree2", 3, 10), ("degree3", 3, 20)])
def test_named_term_set_holds_every_product_up_to_its_degree(name, n_inputs, n_terms):
    E = term_set(name, n_inputs)
    assert E.shape == (n_terms, n_inputs)
    assert len({tuple(row) for row in E}) == n_terms
    assert E.sum(axis=1).max() == int(name[-1])


@pytest.mark.parametrize("name", TERM_SETS)
def test_named_term_set_starts_with_the_constant_node(name):
    assert (term_set(name, 3)[0] == 0).all()


def test_unknown_term_set_is_a_value_error():
    with pytest.raises(ValueError, match="degree1"):
        term_set("cubic", 2)


def test_features_match_the_numpy_reference():
    rng = np.random.default_rng(1)
    E = np.vstack([term_set("degree3", 3), [[4, 0, 1], [0, 5, 2]]])
    for _ in range(50):
        z, scale = rng.normal(0, 2, 3), rng.uniform(0.05, 3, 3)
        np.testing.assert_allclose(features(z, scale, E), honn_regressor(z, scale, E), rtol=1e-14, atol=1e-15)


def test_constant_node_is_one_whatever_the_input():
    E = term_set("degree2", 2)
    assert features([123.0, -7.0], [1.0, 1.0], E)[0] == 1.0


def test_scale_acts_inside_tanh():
    E = term_set("degree1", 2)
    np.testing.assert_allclose(features([2.0, 3.0], [0.5, 2.0], E), features([1.0, 6.0], [1.0, 1.0], E))


def test_features_stay_within_plus_minus_one():
    E = term_set("degree3", 3)
    assert np.abs(features([1e6, -1e6, 0.3], [1.0, 1.0, 1.0], E)).max() <= 1.0


def test_output_is_the_weighted_sum_of_the_features():
    S = np.array([1.0, 0.5, -0.25])
    assert honn_output(np.array([2.0, 4.0, 8.0]), S) == 2.0
