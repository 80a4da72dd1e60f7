# Paper case 2: p_Ld(t) = [cos t, sin t, -(1 + 0.1 t)], starting at rest at p_Ld(0).
name: circle
duration: 15.0
reference: {kind: circle, center: [0.0, 0.0, -1.0], radius: 1.0, omega: 1.0, climb_rate: 0.1}
initial: {p_L: null}
