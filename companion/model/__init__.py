"""Truth dynamics of the quadrotor + slung load (simulator side)."""
