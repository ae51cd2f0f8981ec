# Monte Carlo at alpha = 1.0: mass, inertia and the x disturbance drawn together (the hover's
# own y and z disturbances stay), both controllers: 2 x 200 flights of 40 s.
scenario: hover
duration: 40
late_from: 25
compare: true
success_m: 0.05
fixed: {FOS_ALPHA: 1.0}
random:
  samples: 200
  seed: 11
  UNC_MASS: {uniform: [0.5, 2.0]}
  UNC_INERTIA: {uniform: [0.5, 2.0]}
  DIST_X_AMP: {uniform: [0.0, 3.0]}
