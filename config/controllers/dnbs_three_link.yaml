# DNBS for the three-link example arm: joints 1 and 2 as config/controllers/dnbs.yaml,
# joint 3 (the wrist, 5 Nm) like joint 2 with its torque gain scaled to its limit.
# Untuned, and it does not track: with arm A's gains it diverges on this arm within seconds
# (rtctl run config/three_link.yaml --set controller=config/controllers/dnbs_three_link.yaml).
# Kept as the starting point for tuning (issue 3) and to run DNBS on three joints.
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
  - alpha:              # joint 3, virtual control; inputs [x1, x1d(k+2)]
      terms: degree1
      scale: [1.0, 1.0]
      p0: 4.38
      q: 5.82e-3
      r: 1.0
      eta: 1.0
      error_gain: 48.6     # 1/s per rad of e1
      init_scale: 0.02
    u:                  # joint 3, torque; inputs [x1, x2, alpha]
      terms: degree1
      scale: [1.0, 0.209, 0.192]
      p0: 4.38
      q: 5.82e-3
      r: 1.0
      eta: 1.0
      error_gain: 40      # Nm per rad/s of e2 (joint 2's, scaled by 5/15 Nm)
      init_scale: 0.02
