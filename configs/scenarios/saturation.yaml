# Saturation (issue 6, item 2): a fast large circle that asks for more than the limits.
# p_Ld(t) = [2 cos 3.5t, 2 sin 3.5t, -1.5]: the load's centripetal acceleration is 24.5 m/s^2, so
# the cable (and thrust) must lean ~68 deg plus what the load's swing adds: beyond the 70 deg tilt
# limit of paper_sim/robust, and far beyond it with tighter limits, e.g.
#   --set limits.tilt_max_deg=35 --set limits.thrust_max=4.0
# Expected: graceful degradation (the load flies a smaller, lagging circle, error bounded, no
# divergence), the saturated fraction reported by `companion sim --json`.
name: saturation
duration: 15.0
steady_after: 5.0
reference: {kind: circle, center: [0.0, 0.0, -1.5], radius: 2.0, omega: 3.5, climb_rate: 0.0}
initial: {p_L: null}
