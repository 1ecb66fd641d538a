# An overload for the soak's `play` events: the shoulder asked to swing 0.12 rad at 24 rad/s (3.8 Hz),
# about 70 rad/s^2, which takes more than its drive's 150 Nm; the elbow holds still. The daemon must
# notice (saturation, tracking error) and stop; it must not ride it out silently.
type: paper
joints:
  - {b: 0.3, c: 0.12, d: -2.0, omega: 24.0}
  - {b: 0.4, c: 0.0, d: -2.0, omega: 1.0}
