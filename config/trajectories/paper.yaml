# The paper's reference (Garcia-Hernandez et al. 2011, section 5.3), per joint
#   q_d(t) = (b + c sin(omega t)) (1 - exp(d t^3)),  starting at rest at 0.
type: paper
joints:
  - b: 0.7853981633974483     # rad, pi/4
    c: 0.17453292519943295    # rad, pi/18
    d: -2.0                   # 1/s^3
    omega: 5.0                # rad/s
  - b: 1.0471975511965976     # rad, pi/3
    c: 2.181661564992912      # rad, 25 pi/36
    d: -1.8                   # 1/s^3
    omega: 1.0                # rad/s
