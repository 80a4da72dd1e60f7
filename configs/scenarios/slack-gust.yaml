# Slack cable (issue 6, item 3): hover, then a downburst on the quadrotor (the plant overlay below):
#   companion sim --config robust --scenario slack-gust --json
# A 6 N downward push on the 0.21 kg quadrotor, ramped in 50 ms, exceeds the ~2.5 N hover thrust before
# the loops can react: the quadrotor accelerates down faster than the load, the cable tension
# (T_L ~ (T - Delta_q.q)/m_Q + l|omega|^2) goes negative and the plant (plant.slack_model) flies the
# load free until the cable is taut again. `--json` reports slack: true, min_tension_n <= 0 and a
# note with the number of slack events. The runtime's slack detection is tested against this run.
name: slack-gust
duration: 12.0
steady_after: 9.0
reference: {kind: hover, point: [0.0, 0.0, -2.0]}
initial: {p_L: null}
plant:
  gust: {step_force: [0.0, 0.0, 6.0], step_time: 6.0, ramp_time: 0.05}
