# The paper's "impact of changing any parameter" (ARRO): the paper's move on a grid of carrier
# mass x voltage limit x position gain. One summary row per variant in DIR/sweep.csv.
#
#   ccpr_scenario config/scenarios/paper_sweep.yaml --out out/sweep
scenario:
  name: paper_sweep
  model: paper
  start: [1.8, 0.3, -0.3]
  goal: [1.2, 0.9, -0.9]
  move_start: 0.0
  duration: 4.0
parameters:
  disturbance.wind.enabled: true
sweep:
  mode: grid                    # grid: every combination; list: the i-th value of each key together
  parameters:
    carrier.mass: [2.0, 5.0, 10.0, 20.0]
    motor.voltage_limit: [18.0, 20.0, 22.0, 24.0]
    control.kp: [300.0, 600.0, 1200.0]
