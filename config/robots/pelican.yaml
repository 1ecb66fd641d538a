# Arm B: the Pelican prototype (Kelly, Santibanez, Loria, "Control of Robot
# Manipulators in Joint Space", Springer 2005).  No friction values are
# published for it: friction is zero here; set it with --set if wanted.
name: pelican
gravity: 9.81
payload: 0.0
links:
  - name: shoulder
    length: 0.26
    com: 0.0983
    mass: 6.5225
    inertia: 0.1213
    torque_limit: 150.0
    encoder_counts: 1024000
  - name: elbow
    length: 0.26
    com: 0.0229
    mass: 2.0458
    inertia: 0.0116
    torque_limit: 15.0
    encoder_counts: 655300
