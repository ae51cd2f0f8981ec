# Tune the z channel's FO-SMC gains at alpha = 0.6 on the hover, averaged over 6 draws of
# mass and z disturbance; compared with our defaults on 24 held-out draws.
scenario: hover
duration: 30
fixed: {FOS_ALPHA: 0.6}
gains:
  FOS_K1_Z: [0.5, 5.0]
  FOS_K2_Z: [0.5, 5.0]
  FOS_K3_Z: [0.5, 20.0]
  FOS_K4_Z: [0.1, 10.0]
  FOS_EPS_Z: [0.002, 0.1]
samples:
  n: 6
  seed: 21
  UNC_MASS: {uniform: [0.7, 1.4]}
  DIST_Z_AMP: {uniform: [0.2, 2.0]}
lambda: 0.01
trials: 60
seed: 7
held_out: 24
