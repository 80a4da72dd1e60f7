# The deployments' mission (configs/px4_mocap.yaml mission.reference): a level circle of radius
# 0.8 m, here at 1 m/s (omega 1.25 rad/s; the deployments fly 0.4 pi = 1.257 rad/s), 1.2 m up,
# starting at rest at the circle's start. Fly it with sim.engage_blend_s = 3 as companion run
# engages (mission.blend_s): the grid of docs/design.md does.
#   companion sim --config FILE --scenario mission-circle --set sim.engage_blend_s=3 --json
name: mission-circle
duration: 15.0
steady_after: 5.0
reference: {kind: circle, center: [0.0, 0.0, -1.2], radius: 0.8, omega: 1.25, climb_rate: 0.0}
initial: {p_L: null}
