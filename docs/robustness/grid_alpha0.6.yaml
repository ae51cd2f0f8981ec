# Success region of FO-SMC and twisting at alpha = 0.6: hover (disturbances 0.2 sin in x, y
# from 10, 15 s; z's amplitude swept, from 20 s), success = max error < 5 cm on x, y, z
# over the last 15 s. 5 x 3 x 5 grid, both controllers: 150 flights of 40 s.
scenario: hover
duration: 40
late_from: 25
compare: true
success_m: 0.05
fixed: {FOS_ALPHA: 0.6}
grid:
  UNC_MASS: [0.5, 0.7, 1.0, 1.4, 2.0]
  UNC_INERTIA: [0.5, 1.0, 2.0]
  DIST_Z_AMP: [0.2, 0.5, 1.0, 2.0, 5.0]
