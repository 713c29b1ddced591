# The paper's experiment (section III, Figs. 6-8): a straight trapezoidal move from
# [1.8, 0.3, -0.3] to [1.2, 0.9, -0.9] m at 0.417 m/s path speed, under the wind force
# 200 sin(4 pi t) + 100 sin(8 pi t) N along x (as a force on the carrier: -x, see the
# disturbance section of config/ccpr.yaml and doc/model.md). The rig is config/ccpr.yaml;
# `parameters` overrides its keys for this scenario only.
#
#   ccpr_scenario config/scenarios/paper.yaml --out out/paper
#   ccpr_scenario config/scenarios/paper.yaml --model elastic --set carrier.mass=10.0
scenario:
  name: paper
  model: paper                  # paper (as published) | elastic (physically consistent)
  start: [1.8, 0.3, -0.3]       # [m] the carrier rests here at t = 0
  goal: [1.2, 0.9, -0.9]        # [m]
  move_start: 0.0               # [s] the move begins at once, as in the paper's figures
  duration: 4.0                 # [s] the move ends at 2.742 s; the run goes on, as the figures do
parameters:
  disturbance.wind.enabled: true
  trajectory.max_speed: 0.417   # [m/s] the paper's path speed (section III)
