"""Settle the demo bed, give every particle an upward kick, and watch the kinetic energy
decay again: particle arrays read and changed between runs, a callback every 200 steps.

    python examples/shake_a_bed.py [out-folder]
"""

import sys

import demflow

out = sys.argv[1] if len(sys.argv) > 1 else "out/shake_a_bed"
with demflow.load("configs/demo.yaml", out=out, overwrite=True) as sim:
    log = []
    sim.every(1000, lambda s: log.append((s.step, s.time, s.totals()["ke_trans"])))
    sim.run(12_000)                                  # 0.25 s: the bed falls and settles
    settled = sim.totals()["ke_trans"]
    p = sim.particles("v")
    p["v"][:, 2] += 0.3                              # m/s upwards, every particle
    sim.set(v=p["v"])
    kicked = sim.totals()["ke_trans"]
    sim.run(6000)
    for step, t, ke in log:
        print(f"step {step:6d}  t = {t:.4f} s  kinetic energy {ke:.4e} J")
    print(f"settled {settled:.3e} J; kicked {kicked:.3e} J; 6000 steps later "
          f"{sim.totals()['ke_trans']:.3e} J")
