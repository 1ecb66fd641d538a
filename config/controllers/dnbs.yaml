# rtctl's default DNBS (docs/dnbs.md): consistent e2 sign, each network trained
# on the tick's error before its output, error gains that put e1 and e2 in the
# networks' output units, R = 1, tanh inputs scaled to their ranges.
# Chosen by a short random search on arm A with the paper's trajectories (RK4
# plant with friction, encoder quantization, T = 2.5 ms, 20 s), then alpha's
# error gains halved for robustness to the initial weights; not a tuning.
# Quick check: RMS 5.1e-4 / 1.2e-3 rad, max torque 58 / 10 Nm, all of 10 seeds.
# Unstable with a one-tick actuation delay; tuned for arm A only.
type: dnbs
e2_sign: consistent
train_first: true
seed: 0
joints:
  - alpha:              # joint 1, virtual control; inputs [x1, x1d(k+2)]
      terms: degree2
      scale: [1.0, 1.0]
      p0: 17
      q: 4.45e-2
      r: 1.0
      eta: 1.0
      error_gain: 55       # 1/s per rad of e1
      init_scale: 0.02
    u:                  # joint 1, torque; inputs [x1, x2, alpha]
      terms: degree2
      scale: [1.0, 0.568, 0.214]
      p0: 17
      q: 4.45e-2
      r: 1.0
      eta: 1.0
      error_gain: 1420     # Nm per rad/s of e2
      init_scale: 0.02
  - alpha:              # joint 2, virtual control; inputs [x1, x1d(k+2)]
      terms: degree1
      scale: [1.0, 1.0]
      p0: 4.38
      q: 5.82e-3
      r: 1.0
      eta: 1.0
      error_gain: 48.6     # 1/s per rad of e1
      init_scale: 0.02
    u:                  # joint 2, torque; inputs [x1, x2, alpha]
      terms: degree1
      scale: [1.0, 0.209, 0.192]
      p0: 4.38
      q: 5.82e-3
      r: 1.0
      eta: 1.0
      error_gain: 121     # Nm per rad/s of e2
      init_scale: 0.02
