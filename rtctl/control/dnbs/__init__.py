"""Decentralized neural backstepping (DNBS), Garcia-Hernandez et al. 2011.

Decentralized and model-free: joint i's torque is computed from joint i's
angle x1, velocity x2 and reference alone, by two HONNs (rtctl.control.dnbs.honn) trained
online by one EKF each (rtctl.control.dnbs.ekf).  Per joint, per tick k (eqs. 24-26):

    alpha = w1^T S1(z1),  z1 = [x1(k), x1d(k+2)]         virtual control
    u     = w2^T S2(z2),  z2 = [x1(k), x2(k), alpha]     torque
    e1 = x1d(k) - x1(k)                                  trains network 1
    e2 = alpha - x2(k)  (or the paper's x2 - alpha)      trains network 2

each error e, clipped to an optional error limit, plus an optional rate term
tau (r(k) - r(k-1)) / T with r = e (for alpha with ``e1_rate: ahead``,
r = e1 + kappa (x1d(k+2) - x1d(k)): the reference's look-ahead step, not
clipped), times an error gain (its network's output units per error unit),
trains the EKF (eqs. 14-16).  The nodes other than the constant one (the
"terms") have their own P(0) and Q, may leak and may be bounded.  Outputs may
be clipped to a limit, with no training outwards while there (anti-windup).
By default a network is trained on the tick's error before its output is
computed; ``train_first: false`` computes the outputs from w(k) and trains
after, the most literal reading of eq. 14.
The package: :mod:`.params` (the config keys), :mod:`.honn` and :mod:`.ekf`
(eqs. 3-4, 14-16), :mod:`.layout` (the packed arrays' index table),
:mod:`.kernel` (the law as Numba kernels), :mod:`.bank` (one network per
joint, packed) and :mod:`.controller` (the class the registry names).
:func:`dnbs_joint_step` is one joint's whole law and sees nothing of the
other joints; :func:`dnbs_step` only hands each joint its own slices.  The
choices the paper leaves open are in docs/dnbs.md.
"""

from rtctl.control.dnbs.controller import DNBS
from rtctl.control.dnbs.kernel import dnbs_joint_step, dnbs_step
from rtctl.control.dnbs.params import E2_SIGNS, JointNetworks, Network, Params

__all__ = ["DNBS", "E2_SIGNS", "JointNetworks", "Network", "Params", "dnbs_joint_step", "dnbs_step"]
