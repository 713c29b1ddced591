# The paper's move under uncertainty: the wind's amplitudes and phases, the carrier mass and the
# motor constants drawn at random (one row per run in DIR/montecarlo.csv; percentiles of the
# tracking error, saturation time, slack time and peak rope force in montecarlo_summary.txt and
# montecarlo.png). The same seed gives the same runs, on this machine or a cluster.
#
#   ccpr_scenario config/scenarios/paper_montecarlo.yaml --out out/montecarlo
#   ccpr_scenario config/scenarios/paper_montecarlo.yaml --samples 10000 --seed 7 --dask local:2
scenario:
  name: paper_montecarlo
  model: paper
  start: [1.8, 0.3, -0.3]
  goal: [1.2, 0.9, -0.9]
  move_start: 0.0
  duration: 4.0
parameters:
  disturbance.wind.enabled: true
montecarlo:
  seed: 2026
  samples: 1000
  parameters:
    disturbance.wind.amplitudes: {distribution: relative, percent: 20}   # each sine +-20 %
    disturbance.wind.phases: {distribution: uniform, low: 0.0, high: 6.283185307}
    carrier.mass: {distribution: normal, mean: 5.0, std: 0.5}             # [kg]
    motor.torque_constant: {distribution: relative, percent: 10}          # catalogue tolerance
    motor.back_emf_constant: {distribution: relative, percent: 10}
    motor.armature_resistance: {distribution: relative, percent: 10}
