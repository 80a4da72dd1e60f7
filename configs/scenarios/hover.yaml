# Paper case 1: hover at [2, 2, -1] (1 m up), starting at rest with the load at the origin.
name: hover
duration: 15.0
reference: {kind: hover, point: [2.0, 2.0, -1.0]}
initial: {p_L: [0.0, 0.0, 0.0]}
