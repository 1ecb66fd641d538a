"""DNBS: the Numba kernels against the numpy oracle, decentralization, memory."""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from rtctl.controllers.dnbs import DNBS, JointNetworks, Network, Params, dnbs_joint_step
from rtctl.errors import ConfigError
from rtctl.honn import term_set
from rtctl.robot import Link, Robot
from rtctl.schema import build
from rtctl.trajectory import REF_AHEAD, REF_Q, REF_WIDTH
from tests import dnbs_reference as ref_impl

PROFILES = Path(__file__).resolve().parent.parent / "config" / "controllers"
T = 0.0025


def arm(n=2):
    return Robot("test", tuple(Link(0.45, 0.1, 5.0, 0.1, 150.0, 1024000) for _ in range(n)))


def net(**kw):
    base = dict(p0=10.0, q=0.01, r=1.0, eta=0.8, init_scale=0.5, error_gain=3.0, scale=None)
    base.update(kw)
    return Network(**base)


def params(n=2, **kw):
    joints = [JointNetworks(net(terms="degree2", scale=(0.7, 1.3)),
                            net(terms="degree2", scale=(1.0, 0.2, 0.4), error_gain=40.0))]
    joints += [JointNetworks(net(terms="degree1"),
                             net(exponents=((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (0, 3, 0))))]
    joints += [joints[0]] * (n - 2)
    return Params(joints=tuple(joints), **kw)


def profile(name):
    tree = yaml.safe_load((PROFILES / name).read_text())
    assert tree.pop("type") == "dnbs"
    return build(Params, tree, ("controller",), lambda path: "")


def oracle_nets(c, i):
    """Joint i's networks of controller c, copied into the numpy oracle."""
    return ref_impl.nets_from_controller(c, i)


def random_inputs(rng, n):
    q, dq = rng.normal(0, 1, n), rng.normal(0, 2, n)
    ref = np.zeros((n, REF_WIDTH))
    ref[:, REF_Q] = q + rng.normal(0, 0.05, n)
    ref[:, REF_AHEAD] = ref[:, REF_Q] + rng.normal(0, 0.01, n)
    return q, dq, ref


def run(c, rng, steps):
    tau = np.zeros(c.n_joints)
    out = []
    for _ in range(steps):
        c.step(*random_inputs(rng, c.n_joints), tau)
        out.append(tau.copy())
    return np.array(out)


@pytest.mark.parametrize("train_first", [True, False])
@pytest.mark.parametrize("e2_sign", ["consistent", "paper"])
def test_joint_kernel_matches_the_oracle_on_random_inputs(train_first, e2_sign):
    rng = np.random.default_rng(10)
    c = DNBS(arm(), params(train_first=train_first, e2_sign=e2_sign), T)
    sign = 1.0 if e2_sign == "consistent" else -1.0
    for _ in range(30):
        c.reset()
        i = int(rng.integers(2))
        net1, net2 = oracle_nets(c, i)
        x1, x2, x1d, ahead = rng.normal(0, 1.5, 4)
        args = (c.alpha, c.u)
        slices = []
        for bank in args:
            n = bank.L[i]
            slices += [bank.W[i, :n], bank.P[i, :n, :n], bank.E[i, :n], bank.C[i], bank.hyper[i],
                       bank.Z[i], bank.T[i], bank.S[i, :n], bank.K[i, :n]]
        u = dnbs_joint_step(x1, x2, x1d, ahead, sign, train_first, *slices)
        u_ref = ref_impl.joint_step(net1, net2, x1, x2, x1d, ahead, sign, train_first)
        assert u == pytest.approx(u_ref, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(slices[0], net1.w, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(slices[9], net2.w, rtol=1e-12, atol=1e-12)


def test_controller_matches_the_oracle_over_many_steps():
    rng = np.random.default_rng(11)
    c = DNBS(arm(), params(), T)
    nets = [oracle_nets(c, i) for i in range(2)]
    tau = np.zeros(2)
    for _ in range(500):
        q, dq, ref = random_inputs(rng, 2)
        c.step(q, dq, ref, tau)
        for i, (net1, net2) in enumerate(nets):
            u_ref = ref_impl.joint_step(net1, net2, q[i], dq[i], ref[i, REF_Q], ref[i, REF_AHEAD])
            assert tau[i] == pytest.approx(u_ref, rel=1e-11, abs=1e-12)
    state = c.state_dict()
    for i, (net1, net2) in enumerate(nets):
        np.testing.assert_allclose(state[f"joint{i}.w1"], net1.w, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(state[f"joint{i}.P2"], net2.P, rtol=1e-10, atol=1e-12)


def test_a_joints_torque_ignores_the_other_joints():
    rng = np.random.default_rng(12)
    a, b = DNBS(arm(3), params(3), T), DNBS(arm(3), params(3), T)
    ta, tb = np.zeros(3), np.zeros(3)
    for _ in range(300):
        q, dq, ref = random_inputs(rng, 3)
        a.step(q, dq, ref, ta)
        q[1:], dq[1:], ref[1:] = rng.normal(size=2), rng.normal(size=2), rng.normal(size=(2, REF_WIDTH))
        b.step(q, dq, ref, tb)
        assert ta[0] == tb[0]
    assert ta[1] != tb[1]


def test_same_seed_draws_the_same_initial_weights():
    a, b = DNBS(arm(), params(seed=7), T), DNBS(arm(), params(seed=7), T)
    for key, value in a.state_dict().items():
        assert (value == b.state_dict()[key]).all()


def test_different_seed_draws_different_initial_weights():
    a, b = DNBS(arm(), params(seed=7), T), DNBS(arm(), params(seed=8), T)
    assert not np.allclose(a.state_dict()["joint0.w1"], b.state_dict()["joint0.w1"])


def test_initial_weights_lie_within_the_init_scale():
    c = DNBS(arm(), params(), T)
    w = c.state_dict()["joint1.w2"]
    assert np.abs(w).max() <= 0.5 and np.abs(w).max() > 0.0


def test_reset_restores_the_initial_weights_and_covariance():
    c = DNBS(arm(), params(), T)
    initial = c.state_dict()
    run(c, np.random.default_rng(13), 50)
    c.reset()
    for key, value in initial.items():
        assert (c.state_dict()[key] == value).all()
    np.testing.assert_array_equal(initial["joint0.P1"], 10.0 * np.eye(6))


def test_warmup_leaves_the_initial_state():
    a, b = DNBS(arm(), params(), T), DNBS(arm(), params(), T)
    a.warmup()
    for key, value in b.state_dict().items():
        assert (a.state_dict()[key] == value).all()


def test_state_dict_round_trip_continues_identically():
    rng = np.random.default_rng(14)
    a = DNBS(arm(), params(), T)
    run(a, rng, 100)
    saved = a.state_dict()
    b = DNBS(arm(), params(seed=99), T)
    b.load_state(saved)
    inputs = np.random.default_rng(15)
    np.testing.assert_array_equal(run(a, inputs, 50), run(b, np.random.default_rng(15), 50))


def test_load_state_rejects_a_wrong_shape():
    c = DNBS(arm(), params(), T)
    state = c.state_dict()
    state["joint1.P2"] = np.eye(3)
    with pytest.raises(ConfigError, match=r"joint1\.P2 has shape \(3, 3\), expected \(6, 6\)"):
        c.load_state(state)


def test_is_finite_turns_false_on_a_nan_weight():
    c = DNBS(arm(), params(), T)
    assert c.is_finite()
    c.u.W[1, 0] = np.nan
    assert not c.is_finite()


def test_e2_sign_conventions_train_network_2_in_opposite_directions():
    # velocity below alpha: the consistent sign raises the trained torque, the paper's lowers it
    steps = {}
    for sign in ("consistent", "paper"):
        c = DNBS(arm(), params(e2_sign=sign), T)
        w_before = c.state_dict()["joint0.w2"]
        q, dq, ref = np.zeros(2), np.full(2, -5.0), np.zeros((2, REF_WIDTH))
        c.step(q, dq, ref, np.zeros(2))
        steps[sign] = c.state_dict()["joint0.w2"] - w_before
    np.testing.assert_allclose(steps["paper"], -steps["consistent"], rtol=1e-12)
    S2 = ref_impl.honn_regressor([0.0, -5.0, 0.0], (1.0, 0.2, 0.4), term_set("degree2", 3))
    assert steps["consistent"] @ S2 > 0 > steps["paper"] @ S2


def test_wrong_joint_count_names_the_key():
    with pytest.raises(ConfigError, match=r"controller\.joints: 2 values given, the robot has 3 joints"):
        DNBS(arm(3), params(2), T)


def test_wrong_scale_length_names_the_network():
    p = params()
    bad = replace(p.joints[0], u=replace(p.joints[0].u, scale=(1.0, 1.0)))
    with pytest.raises(ConfigError, match=r"controller\.joints\[0\]\.u\.scale: 2 values given, the network has 3"):
        DNBS(arm(), replace(p, joints=(bad, p.joints[1])), T)


def test_exponent_row_of_the_wrong_width_names_the_row():
    p = params()
    bad = replace(p.joints[1], alpha=replace(p.joints[1].alpha, exponents=((0, 0), (1, 0, 0))))
    with pytest.raises(ConfigError, match=r"joints\[1\]\.alpha\.exponents\[1\]: 3 exponents given"):
        DNBS(arm(), replace(p, joints=(p.joints[0], bad)), T)


def test_paper_profile_keeps_the_kalman_gain_below_1e_5_for_20_seconds():
    c = DNBS(arm(), profile("dnbs_paper.yaml"), T)
    rng = np.random.default_rng(16)
    largest = 0.0
    tau = np.zeros(2)
    for _ in range(int(20.0 / T)):
        c.step(*random_inputs(rng, 2), tau)
        largest = max(largest, np.abs(c.alpha.K).max(), np.abs(c.u.K).max())
    # P grows by Q = 1000 a tick to ~8e6 while R = 1e12 keeps K = P H / R tiny
    assert 1e-7 < largest < 1e-5


def test_paper_profile_torque_stays_small_for_20_seconds():
    c = DNBS(arm(), profile("dnbs_paper.yaml"), T)
    torques = run(c, np.random.default_rng(17), int(20.0 / T))
    assert np.abs(torques).max() < 1.0


@pytest.mark.parametrize("name", ["dnbs.yaml", "dnbs_paper.yaml"])
def test_profile_builds_against_the_schema(name):
    assert len(profile(name).joints) == 2
