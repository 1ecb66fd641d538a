"""DNBS: the Numba kernels against the numpy oracle, decentralization, memory."""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from rtctl.control.dnbs import DNBS, JointNetworks, Network, Params, dnbs_joint_step
from rtctl.control.dnbs.honn import term_set
from rtctl.model.errors import ConfigError
from rtctl.model.robot import Link, Robot
from rtctl.model.schema import build
from rtctl.model.trajectory import REF_AHEAD, REF_Q, REF_WIDTH

import dnbs_reference as ref_impl

PROFILES = Path(__file__).resolve().parent.parent / "config" / "controllers"
T = 0.0025


def arm(n=2):
    return Robot("test", tuple(Link(0.45, 0.1, 5.0, 0.1, 150.0, 1024000) for _ in range(n)))


def net(**kw):
    base = dict(p0=10.0, q=0.01, r=1.0, eta=0.8, init_scale=0.5, error_gain=3.0, scale=None)
    base.update(kw)
    return Network(**base)


def params(n=2, **kw):
    """Two joints unlike each other (term sets of different sizes, so the banks are padded);
    between them every option of a network is set somewhere."""
    feedforward = 0.7 if kw.get("e1_rate") == "ahead" else None
    joints = [JointNetworks(net(terms="degree2", scale=(0.7, 1.3), offset=(0.3, -0.2), error_rate=0.01,
                                feedforward=feedforward, p0_terms=0.5, error_limit=0.4, hold_band=0.06),
                            net(terms="degree2", scale=(1.0, 0.2, 0.4), error_gain=40.0, error_rate=0.05,
                                error_limit=1.5, output_limit=2.0, q_terms=1e-3, p0_terms=1.0,
                                leak_terms=2.0, bound_terms=0.3))]
    # joint 1's u has its constant node in row 3, not row 0
    joints += [JointNetworks(net(terms="degree1", error_limit=0.05, output_limit=0.5, error_rate=0.02),
                             net(exponents=((1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0), (1, 1, 1), (0, 3, 0)),
                                 offset=(0.5, 0.0, -1.0), leak_terms=1.0, bound_terms=0.8))]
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
    """Random measurements and references; one tick in four the reference stands still."""
    q, dq = rng.normal(0, 1, n), rng.normal(0, 2, n)
    ref = np.zeros((n, REF_WIDTH))
    ref[:, REF_Q] = q + rng.normal(0, 0.05, n)
    ref[:, REF_AHEAD] = ref[:, REF_Q] + (rng.normal(0, 0.01, n) if rng.uniform() < 0.75 else 0.0)
    return q, dq, ref


def run(c, rng, steps):
    tau = np.zeros(c.n_joints)
    out = []
    for _ in range(steps):
        c.step(*random_inputs(rng, c.n_joints), tau)
        out.append(tau.copy())
    return np.array(out)


@pytest.mark.parametrize("e1_rate", ["now", "ahead"])
@pytest.mark.parametrize("train_first", [True, False])
@pytest.mark.parametrize("e2_sign", ["consistent", "paper"])
def test_joint_kernel_matches_the_oracle_on_random_inputs(train_first, e2_sign, e1_rate):
    rng = np.random.default_rng(10)
    c = DNBS(arm(), params(train_first=train_first, e2_sign=e2_sign, e1_rate=e1_rate), T)
    ahead = e1_rate == "ahead"
    sign = 1.0 if e2_sign == "consistent" else -1.0
    for trial in range(30):
        if trial % 3 == 0:   # otherwise carry on: the error-rate memory holds the last tick's error
            c.reset()
        i = int(rng.integers(2))
        net1, net2 = oracle_nets(c, i)
        x1, x2, x1d, x1d_ahead = rng.normal(0, 1.5, 4)
        args = (c.alpha, c.u)
        slices = []
        for bank in args:
            n = bank.L[i]
            slices += [bank.W[i, :n], bank.P[i, :n, :n], bank.E[i, :n], bank.X[i], bank.hyper[i], bank.N[i, :, :n]]
        u = dnbs_joint_step(x1, x2, x1d, x1d_ahead, sign, train_first, ahead, *slices)
        u_ref = ref_impl.joint_step(net1, net2, x1, x2, x1d, x1d_ahead, sign, train_first, ahead)
        assert u == pytest.approx(u_ref, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(slices[0], net1.w, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(slices[6], net2.w, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("e1_rate", ["now", "ahead"])
def test_controller_matches_the_oracle_over_many_steps(e1_rate):
    rng = np.random.default_rng(11)
    c = DNBS(arm(), params(e1_rate=e1_rate), T)
    reference = ref_impl.ReferenceDNBS(c)
    nets = reference.nets
    tau = np.zeros(2)
    for _ in range(500):
        q, dq, ref = random_inputs(rng, 2)
        c.step(q, dq, ref, tau)
        # rounding grows over 500 ticks (error_rate differences it): 1e-9 here, 1e-12 per tick above
        np.testing.assert_allclose(tau, reference.step(q, dq, ref), rtol=1e-9, atol=1e-12)
    state = c.state_dict()
    for i, (net1, net2) in enumerate(nets):
        np.testing.assert_allclose(state[f"joint{i}.w1"], net1.w, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(state[f"joint{i}.P2"], net2.P, rtol=1e-9, atol=1e-12)
        assert state[f"joint{i}.m2"][0] == pytest.approx(net2.last_error, rel=1e-9, abs=1e-12)
        assert state[f"joint{i}.m2"][1] == net2.saturated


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
    np.testing.assert_array_equal(initial["joint1.P1"], 10.0 * np.eye(3))


def test_p0_terms_sets_the_initial_covariance_of_every_node_but_the_constant():
    c = DNBS(arm(), params(), T)
    np.testing.assert_array_equal(c.state_dict()["joint0.P1"], np.diag([10.0] + [0.5] * 5))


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


@pytest.mark.parametrize("key, constant", [("joint0.w2", 0), ("joint0.w1", 0), ("joint1.w2", 3)])
def test_a_warm_start_of_the_terms_restarts_the_constant_nodes(key, constant):
    a = DNBS(arm(), params(), T)
    run(a, np.random.default_rng(14), 100)
    b = DNBS(arm(), params(seed=99), T)
    fresh = b.state_dict()
    b.load_state(a.state_dict())
    b.start_warm()
    learned, warm = a.state_dict(), b.state_dict()
    terms = np.arange(len(warm[key])) != constant
    assert warm[key][constant] == fresh[key][constant]
    np.testing.assert_array_equal(warm[key][terms], learned[key][terms])
    P, P_key = warm[key.replace("w", "P")], key.replace("w", "P")
    assert P[constant, constant] == fresh[P_key][constant, constant]
    assert not P[constant, terms].any() and not P[terms, constant].any()
    np.testing.assert_array_equal(P[np.ix_(terms, terms)], learned[P_key][np.ix_(terms, terms)])
    assert not warm[key.replace("w", "m")].any()


def test_warm_start_all_keeps_every_weight():
    a = DNBS(arm(), params(), T)
    run(a, np.random.default_rng(14), 100)
    b = DNBS(arm(), params(seed=99, warm_start="all"), T)
    b.load_state(a.state_dict())
    b.start_warm()
    for key, value in a.state_dict().items():
        np.testing.assert_array_equal(b.state_dict()[key], value)


def test_load_state_rejects_weights_of_another_term_order():
    p = params()
    j = p.joints[1]
    reordered = replace(j, u=replace(j.u, exponents=tuple(reversed(j.u.exponents))))
    saved = DNBS(arm(), p, T).state_dict()
    c = DNBS(arm(), replace(p, joints=(p.joints[0], reordered)), T)
    with pytest.raises(ConfigError, match=r"joint1\.E2: saved for the terms \[\[1, 0, 0\]"):
        c.load_state(saved)


def test_load_state_accepts_a_state_saved_without_term_sets():
    a = DNBS(arm(), params(), T)
    state = {k: v for k, v in a.state_dict().items() if ".E" not in k}
    b = DNBS(arm(), params(seed=5), T)
    b.load_state(state)
    np.testing.assert_array_equal(b.state_dict()["joint0.w1"], state["joint0.w1"])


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
        p = params(e2_sign=sign)
        j0 = p.joints[0]   # without the leak and the bound, which act whatever the error's sign, and the hold
        j0 = replace(j0, alpha=replace(j0.alpha, hold_band=None), u=replace(j0.u, leak_terms=0.0, bound_terms=None))
        p = replace(p, joints=(j0,) + p.joints[1:])
        c = DNBS(arm(), p, T)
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


def test_error_rate_adds_the_errors_change_to_the_training_error():
    # constant node only, R << P: the output moves by eta g (e + tau/T (e - e_prev)) a tick
    alone = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, error_gain=2.0,
                    exponents=((0, 0),), error_rate=0.01)
    u_net = Network(p0=1.0, q=0.0, r=1e-12, eta=1.0, init_scale=0.0, exponents=((0, 0, 0),))
    c = DNBS(arm(1), Params(joints=(JointNetworks(alone, u_net),)), T)
    ref = np.zeros((1, REF_WIDTH))
    alphas = []
    for x1 in (-0.1, -0.1, -0.3):            # e1 = 0.1, 0.1, 0.3
        c.step(np.array([x1]), np.zeros(1), ref, np.zeros(1))
        alphas.append(c.alpha.W[0, 0])
    steps = np.diff([0.0] + alphas)
    np.testing.assert_allclose(steps, [2 * (0.1 + 4 * 0.1), 2 * 0.1, 2 * (0.3 + 4 * 0.2)], rtol=1e-9)


def integrator_joint(**u_kw):
    """One joint whose networks are constant nodes only, R << P: each is an integrator of gain g."""
    alpha = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, error_gain=1.0, exponents=((0, 0),))
    u_net = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, error_gain=1.0, exponents=((0, 0, 0),),
                    **u_kw)
    return DNBS(arm(1), Params(joints=(JointNetworks(alpha, u_net),)), T)


def test_output_limit_clips_the_torque_and_stops_its_training_outwards():
    c = integrator_joint(output_limit=2.0)
    ref, tau = np.zeros((1, REF_WIDTH)), np.zeros(1)
    for _ in range(10):                      # x2 far below alpha: e2 > 0 pushes u up every tick
        c.step(np.zeros(1), np.array([-1.0]), ref, tau)
    assert tau[0] == 2.0
    assert c.u.W[0, 0] < 3.0                 # stopped near the limit, not 10 ticks of +1 on top of it
    c.step(np.zeros(1), np.array([5.0]), ref, tau)   # the error turns: u comes back at once
    assert tau[0] < 2.0


def test_a_saturated_torque_stops_alphas_training_in_the_same_direction():
    c = integrator_joint(output_limit=0.5)
    ref, tau = np.zeros((1, REF_WIDTH)), np.zeros(1)
    ref[0, REF_Q] = ref[0, REF_AHEAD] = 1.0  # e1 = 1 pushes alpha up, alpha pushes u up
    for _ in range(5):
        c.step(np.zeros(1), np.zeros(1), ref, tau)
    assert tau[0] == 0.5
    alpha = c.alpha.W[0, 0]
    c.step(np.zeros(1), np.zeros(1), ref, tau)
    assert c.alpha.W[0, 0] == alpha


def test_error_limit_bounds_one_ticks_update():
    c = integrator_joint()
    c = DNBS(arm(1), replace(c.params, joints=(replace(c.params.joints[0], alpha=replace(
        c.params.joints[0].alpha, error_limit=0.01)),)), T)
    ref = np.zeros((1, REF_WIDTH))
    ref[0, REF_Q] = 0.5                      # a set-point step of 0.5 rad
    c.step(np.zeros(1), np.zeros(1), ref, np.zeros(1))
    assert c.alpha.W[0, 0] == pytest.approx(0.01)


def test_q_terms_sets_q_on_every_node_but_the_constant():
    p = params()
    nets = replace(p.joints[0], u=replace(p.joints[0].u, q=0.5, q_terms=1e-4))
    c = DNBS(arm(), replace(p, joints=(nets, p.joints[1])), T)
    np.testing.assert_array_equal(c.u.Q[0, :10], [0.5] + [1e-4] * 9)
    np.testing.assert_array_equal(c.u.Q[1, :6], [p.joints[1].u.q] * 6)   # q_terms unset: q everywhere


def test_e1_rate_ahead_differences_e1_plus_the_look_ahead_step():
    alpha = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, exponents=((0, 0),), error_rate=T)
    u_net = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, exponents=((0, 0, 0),))
    c = DNBS(arm(1), Params(joints=(JointNetworks(alpha, u_net),), e1_rate="ahead"), T)
    ref = np.zeros((1, REF_WIDTH))
    ref[0, REF_AHEAD] = 0.2                  # x1d(k) = x1 = 0: e1 = 0, the look-ahead error 0.2
    c.step(np.zeros(1), np.zeros(1), ref, np.zeros(1))
    assert c.alpha.W[0, 0] == pytest.approx(0.2)   # e1 + (tau / T)(0.2 - 0) = 0.2


def ahead_joint(**alpha_kw):
    """One joint, constant-node networks, e1_rate ahead; alpha's network configured by alpha_kw."""
    alpha = Network(**{"p0": 1.0, "q": 1.0, "r": 1e-12, "eta": 1.0, "init_scale": 0.0, "exponents": ((0, 0),),
                       **alpha_kw})
    u_net = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, exponents=((0, 0, 0),))
    return DNBS(arm(1), Params(joints=(JointNetworks(alpha, u_net),), e1_rate="ahead"), T)


def test_feedforward_hands_alpha_its_share_of_the_reference_velocity_whatever_the_gain():
    for gain, tau in ((2.0, 0.01), (8.0, 0.02)):     # 2 g tau = 0.04, 0.32: neither is 0.8
        c = ahead_joint(error_gain=gain, error_rate=tau, feedforward=0.8)
        ref = np.zeros((1, REF_WIDTH))
        ref[0, REF_AHEAD] = 2 * T * 0.5      # the reference moves at 0.5 rad/s; x1 = x1d(k) = 0
        c.step(np.zeros(1), np.zeros(1), ref, np.zeros(1))
        assert c.alpha.W[0, 0] == pytest.approx(0.8 * 0.5)


def test_the_error_limit_clips_e1_but_not_the_look_ahead_step():
    c = ahead_joint(error_rate=T, error_limit=0.01)
    ref = np.zeros((1, REF_WIDTH))
    ref[0, REF_AHEAD] = 0.2                  # e1 = 0, a look-ahead step of 0.2 rad
    c.step(np.zeros(1), np.zeros(1), ref, np.zeros(1))
    assert c.alpha.W[0, 0] == pytest.approx(0.2)


def test_a_hold_band_on_u_is_refused():
    p = params()
    j = p.joints[1]
    with pytest.raises(ConfigError, match=r"controller\.joints\[1\]\.u\.hold_band: an option of alpha"):
        DNBS(arm(), replace(p, joints=(p.joints[0], replace(j, u=replace(j.u, hold_band=1e-5)))), T)


@pytest.mark.parametrize("where, e1_rate, reason", [("u", "ahead", "alpha.s network only"),
                                                     ("alpha", "ahead", "needs an error_rate"),
                                                     ("alpha", "now", "needs e1_rate: ahead")])
def test_a_feedforward_that_cannot_act_is_refused(where, e1_rate, reason):
    p = params(e1_rate=e1_rate)
    j = p.joints[1]
    net = replace(getattr(j, where), feedforward=0.5, error_rate=0.0 if reason == "needs an error_rate" else 0.02)
    with pytest.raises(ConfigError, match=rf"controller\.joints\[1\]\.{where}\.feedforward: .*{reason}"):
        DNBS(arm(), replace(p, joints=(p.joints[0], replace(j, **{where: net}))), T)


def test_a_leak_of_the_whole_weight_per_tick_is_refused():
    p = params()
    j = p.joints[0]
    with pytest.raises(ConfigError, match=r"controller\.joints\[0\]\.u\.leak_terms: 500.0 1/s"):
        DNBS(arm(), replace(p, joints=(replace(j, u=replace(j.u, leak_terms=500.0)), p.joints[1])), T)


def test_at_a_standstill_within_the_hold_band_neither_network_trains():
    c = ahead_joint(hold_band=1e-5)
    ref = np.zeros((1, REF_WIDTH))
    ref[0, REF_Q] = ref[0, REF_AHEAD] = 0.3          # standing still at 0.3 rad
    before = c.state_dict()
    c.step(np.array([0.3 - 0.5e-5]), np.zeros(1), ref, np.zeros(1))   # within the band: hold
    after = c.state_dict()
    for key in ("joint0.w1", "joint0.P1", "joint0.w2", "joint0.P2"):
        np.testing.assert_array_equal(after[key], before[key])
    c.step(np.array([0.3 - 2e-5]), np.zeros(1), ref, np.zeros(1))     # outside it: trains
    assert c.state_dict()["joint0.w1"][0] != before["joint0.w1"][0]


def test_a_moving_reference_trains_even_within_the_hold_band():
    c = ahead_joint(hold_band=1e-5, error_rate=T)
    ref = np.zeros((1, REF_WIDTH))
    ref[0, REF_Q], ref[0, REF_AHEAD] = 0.3, 0.3001
    c.step(np.array([0.3]), np.zeros(1), ref, np.zeros(1))
    assert c.state_dict()["joint0.w1"][0] != 0.0


def test_the_leak_shrinks_the_terms_weights_but_not_the_constant_nodes():
    p = params()
    j = p.joints[1]                          # alpha: degree1, constant node first
    c = DNBS(arm(), replace(p, joints=(p.joints[0], replace(j, alpha=replace(j.alpha, eta=0.0, leak_terms=4.0)))), T)
    w0 = c.alpha.W[1, :3].copy()
    c.step(np.zeros(2), np.zeros(2), np.zeros((2, REF_WIDTH)), np.zeros(2))   # eta 0: only the leak acts
    np.testing.assert_allclose(c.alpha.W[1, :3], w0 * [1.0, 1 - 4.0 * T, 1 - 4.0 * T], rtol=1e-12)


def test_the_bound_holds_every_term_weight_but_not_the_constant_nodes():
    c = DNBS(arm(), params(), T)             # joint 0's u: bound_terms 0.3, error gain 40
    run(c, np.random.default_rng(21), 300)
    w = c.u.W[0, :c.u.L[0]]
    assert np.abs(w[1:]).max() == pytest.approx(0.3)
    assert abs(w[0]) > 0.3


def test_offset_centres_the_input_inside_tanh():
    a = DNBS(arm(), params(), T)
    p = params()
    shifted = replace(p.joints[0], alpha=replace(p.joints[0].alpha, offset=(0.0, 0.0)))
    b = DNBS(arm(), replace(p, joints=(shifted, p.joints[1])), T)
    q, dq, ref = np.array([0.3, 0.0]), np.zeros(2), np.zeros((2, REF_WIDTH))
    ref[0, REF_AHEAD] = -0.2
    a.step(q, dq, ref, np.zeros(2))
    b.step(q, dq, ref, np.zeros(2))
    np.testing.assert_allclose(a.alpha.S[0, 1:3], [0.0, 0.0], atol=1e-15)   # tanh(c (z - o)) at z = o
    assert np.abs(b.alpha.S[0, 1:3]).min() > 0.1


def test_wrong_offset_length_names_the_network():
    p = params()
    bad = replace(p.joints[1], u=replace(p.joints[1].u, offset=(1.0,)))
    with pytest.raises(ConfigError, match=r"controller\.joints\[1\]\.u\.offset: 1 values given"):
        DNBS(arm(), replace(p, joints=(p.joints[0], bad)), T)


@pytest.mark.parametrize("name", ["dnbs.yaml", "dnbs_paper.yaml", "dnbs_pelican.yaml", "dnbs_bus.yaml"])
def test_profile_builds_against_the_schema(name):
    assert len(profile(name).joints) == 2


# ---------------------------------------------------------------------------- the limits that bind, counted

def clipped_joint(alpha_limit=0.2, u_limit=2.0):
    """One joint of two integrators (constant nodes, R << P), alpha's and u's outputs clipped."""
    alpha = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, exponents=((0, 0),), output_limit=alpha_limit)
    u_net = Network(p0=1.0, q=1.0, r=1e-12, eta=1.0, init_scale=0.0, exponents=((0, 0, 0),), output_limit=u_limit)
    return DNBS(arm(1), Params(joints=(JointNetworks(alpha, u_net),)), T)


def test_the_steps_at_each_output_limit_are_counted_per_joint_until_reset():
    c = clipped_joint()
    ref, tau, probes = np.zeros((1, REF_WIDTH)), np.zeros(1), np.zeros((1, len(DNBS.PROBES)))
    ref[0, REF_Q] = ref[0, REF_AHEAD] = 1.0      # e1 = 1 drives alpha to its limit, alpha drives u up to its
    alpha_at, u_at = 0, 0
    for _ in range(30):
        c.step(np.zeros(1), np.zeros(1), ref, tau)
        c.probe(np.zeros(1), np.zeros(1), ref, probes)
        alpha_at += abs(probes[0, 0]) >= 0.2
        u_at += abs(tau[0]) >= 2.0
    assert 0 < u_at < 30 and alpha_at == 30
    assert c.limit_counts() == {"alpha.output_limit": [30], "u.output_limit": [u_at]}
    c.reset()
    assert c.limit_counts() == {"alpha.output_limit": [0], "u.output_limit": [0]}


def test_only_the_output_limits_a_profile_sets_are_counted():
    c = clipped_joint(alpha_limit=None)
    assert list(c.limit_counts()) == ["u.output_limit"] and c.velocity_limits() is None


def test_the_velocity_limits_are_alphas_output_limits():
    c = DNBS(arm(), profile("dnbs_tuned.yaml"), T)
    np.testing.assert_array_equal(c.velocity_limits(), [3.0, 5.0])


def test_the_counts_are_not_part_of_the_memory_a_weights_file_keeps():
    c = clipped_joint()
    assert all(value.shape == (2,) for key, value in c.state_dict().items() if ".m" in key)
