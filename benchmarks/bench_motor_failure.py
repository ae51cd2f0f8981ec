"""What the FO-SMC and the twisting baseline do when one motor loses thrust (docs/failures.md).

Hover at 2.5 m for 10 s, then motor 1 gives the listed share of its commanded thrust for 10 s
(ClosedLoop.update(motor_efficiency=...)); prints a markdown table. Deterministic.
"""
import numpy as np, math
from fosmc_sitl.sim import ClosedLoop, LoopConfig, REC_COLUMNS
col = {c: i for i, c in enumerate(REC_COLUMNS)}
rows = []
for ctrl in ("fosmc", "twisting"):
    for alpha in (0.6, 1.0):
        for eff in (1.0, 0.9, 0.75, 0.5, 0.25, 0.0):
            loop = ClosedLoop(LoopConfig(alpha=alpha, controller=ctrl))
            loop.reset((0, 0, 0), 0); loop.armed = True; loop.set_reference((0, 0, 2.5), 0.0)
            st, r0 = loop.run(10000)
            loop.update(motor_efficiency=(eff, 1, 1, 1))
            st, r = loop.run(10000)
            n = len(r)
            pos = r[:, [col["x"], col["y"], col["z"]]] - np.array([0, 0, 2.5])
            err = np.linalg.norm(pos, axis=1)
            late = err[n // 2:] if n > 100 else err
            yaw = np.abs(r[:, col["psi"]])
            rows.append((ctrl, alpha, eff, st.name, n / 1000, err.max(), late.mean(), yaw.max(),
                         np.abs(r[:, col["phi"]]).max(), r[-1, col["z"]]))
print("| controller | alpha | motor 1 thrust | status | flown (s) | max pos error (m) | mean error, last 5 s (m) | max |yaw| (rad) | max |roll| (rad) | final z (m) |")
print("|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    print("| %s | %.1f | %.0f %% | %s | %.1f | %.3g | %.3g | %.3g | %.3g | %.3f |" % (r[0], r[1], 100 * r[2], *r[3:]))
