# Is twisting's small region its gains? The z channel's r1, r2 raised towards the bound of a
# mass error (g (1/m - 1): 3.9 m/s^2 at 0.7, 2.8 at 1.4) at alpha = 0.6; r1 <= r2
# combinations are refused by the science (status REFUSED). 3 x 3 x 3 x 3 = 81 flights of 40 s.
scenario: hover
duration: 40
late_from: 25
controller: twisting
success_m: 0.05
fixed: {FOS_ALPHA: 0.6}
grid:
  FOS_R1_Z: [0.6, 3.0, 12.0]
  FOS_R2_Z: [0.3, 1.5, 6.0]
  UNC_MASS: [0.7, 1.0, 1.4]
  DIST_Z_AMP: [0.2, 1.0, 2.0]
