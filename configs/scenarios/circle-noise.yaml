# Paper case 3: case 2 with zero-mean Gaussian noise on p_L (0.05 m) and v_L (0.1 m/s), seeded.
name: circle-noise
duration: 15.0
reference: {kind: circle, center: [0.0, 0.0, -1.0], radius: 1.0, omega: 1.0, climb_rate: 0.1}
initial: {p_L: null}
noise: {sigma_p: 0.05, sigma_v: 0.1}
