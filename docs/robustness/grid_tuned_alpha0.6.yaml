# The grid of grid_alpha0.6.yaml flown by FO-SMC with the z gains tune_alpha0.6.yaml found
# (fosmc-sim tune ... ; values copied from its best.params): 75 flights of 40 s.
scenario: hover
duration: 40
late_from: 25
success_m: 0.05
fixed: {FOS_ALPHA: 0.6, FOS_K1_Z: 4.983466914788063, FOS_K2_Z: 1.2879080325060663, FOS_K3_Z: 18.534376661610587, FOS_K4_Z: 9.685943916964252, FOS_EPS_Z: 0.019588588431844953}
grid:
  UNC_MASS: [0.5, 0.7, 1.0, 1.4, 2.0]
  UNC_INERTIA: [0.5, 1.0, 2.0]
  DIST_Z_AMP: [0.2, 0.5, 1.0, 2.0, 5.0]
