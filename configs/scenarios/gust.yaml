# Wind gusts (issue 6, item 3) on paper case 2's climbing circle. A scenario file holds only the
# scenario section; the gust is a plant setting (model/disturbances.py), given on the command line:
#   step:       --set plant.gust.step_force=[0.5,-0.3,0.0] --set plant.gust.step_time=7 --set plant.gust.ramp_time=0.5
#   turbulence: --set plant.gust.turbulence_sigma=0.2 --set plant.gust.turbulence_tau=1.0
# (N on the quadrotor; a 1-cos step and Dryden-like first-order coloured noise seeded by --seed), e.g.
#   companion sim --config robust --scenario gust --set plant.gust.step_force=[0.5,-0.3,0.0] \
#     --set plant.gust.step_time=7 --set plant.gust.turbulence_sigma=0.2 --json
# docs/robust_results.md lists the measured numbers.
name: gust
duration: 15.0
steady_after: 5.0
reference: {kind: circle, center: [0.0, 0.0, -1.0], radius: 1.0, omega: 1.0, climb_rate: 0.1}
initial: {p_L: null}
