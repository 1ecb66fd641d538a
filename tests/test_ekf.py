"""rtctl.control.dnbs.ekf: the scalar-output EKF training step (eqs. 14-16)."""
import numpy as np

from rtctl.control.dnbs.ekf import ekf_update

from dnbs_reference import ekf_step


def random_spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def test_update_matches_the_numpy_reference():
    rng = np.random.default_rng(2)
    for _ in range(50):
        n = int(rng.integers(1, 12))
        w, P, H = rng.normal(size=n), random_spd(rng, n), rng.normal(size=n)
        e, q, r, eta = rng.normal(), rng.uniform(0, 2), 10 ** rng.uniform(-3, 3), rng.uniform()
        w_ref, P_ref, K_ref = ekf_step(w, P, H, e, q, r, eta)
        K = np.zeros(n)
        ekf_update(w, P, H, e, np.full(n, q), r, eta, K)
        np.testing.assert_allclose(w, w_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(P, P_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(K, K_ref, rtol=1e-12, atol=1e-15)


def test_covariance_stays_exactly_symmetric():
    rng = np.random.default_rng(3)
    n = 10
    w, P, K = np.zeros(n), random_spd(rng, n), np.zeros(n)
    for _ in range(2000):
        ekf_update(w, P, rng.normal(size=n), rng.normal(), np.full(n, 1e-3), 0.1, 1.0, K)
    assert (P == P.T).all()


def test_learns_a_linear_in_weights_target():
    rng = np.random.default_rng(4)
    n = 6
    w_true = rng.normal(size=n)
    w, P, K = np.zeros(n), 100.0 * np.eye(n), np.zeros(n)
    first = []
    for k in range(400):
        H = np.tanh(rng.normal(size=n))
        e = w_true @ H - w @ H        # the output error the EKF is meant for
        if k < 20:
            first.append(abs(e))
        ekf_update(w, P, H, e, np.full(n, 1e-6), 0.01, 1.0, K)
    assert np.abs(w - w_true).max() < 1e-3 * np.mean(first)


def test_one_step_moves_the_output_by_at_most_eta_times_the_error():
    # H^T K = H^T P H / (R + H^T P H) < 1: a scalar EKF never overshoots its target,
    # which is why DNBS needs an error gain to reach useful torque (docs/dnbs.md).
    rng = np.random.default_rng(5)
    n = 5
    w, P, H, K = np.zeros(n), 1e6 * np.eye(n), rng.normal(size=n), np.zeros(n)
    ekf_update(w, P, H, 2.0, np.zeros(len(w)), 1.0, 0.7, K)
    assert 0.7 * 2.0 * 0.999 < w @ H < 0.7 * 2.0


def test_zero_learning_rate_keeps_the_weights():
    w, P, K = np.ones(3), np.eye(3), np.zeros(3)
    ekf_update(w, P, np.ones(3), 5.0, np.full(3, 0.1), 1.0, 0.0, K)
    assert (w == 1.0).all()


def test_large_r_gives_a_gain_near_p_h_over_r():
    n = 4
    P, H, K = 100.0 * np.eye(n), np.full(n, 0.5), np.zeros(n)
    ekf_update(np.zeros(n), P, H, 0.0, np.full(n, 1000.0), 1e12, 1.0, K)
    np.testing.assert_allclose(K, 100.0 * H / 1e12, rtol=1e-9)


def test_q_is_added_node_by_node():
    P, K = np.eye(3), np.zeros(3)
    ekf_update(np.zeros(3), P, np.zeros(3), 0.0, np.array([1.0, 0.1, 0.0]), 1.0, 1.0, K)
    np.testing.assert_array_equal(np.diag(P), [2.0, 1.1, 1.0])
