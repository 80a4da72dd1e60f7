# Wind gusts (issue 6, item 3) on paper case 2's climbing circle: a 0.58 N step on the quadrotor at
# 7 s (1-cos ramp over 0.5 s) plus Dryden-like first-order turbulence (0.2 N, 1 s correlation),
# seeded by --seed. docs/robust_results.md lists the measured numbers.
#   companion sim --config robust --scenario gust --json
name: gust
duration: 15.0
steady_after: 5.0
reference: {kind: circle, center: [0.0, 0.0, -1.0], radius: 1.0, omega: 1.0, climb_rate: 0.1}
initial: {p_L: null}
plant:
  gust: {step_force: [0.5, -0.3, 0.0], step_time: 7.0, ramp_time: 0.5, turbulence_sigma: 0.2, turbulence_tau: 1.0}
