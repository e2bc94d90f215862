"""A sphere dropped on the floor, driven from Python: its height is recorded by a callback,
and the restitution coefficient of the first bounce is compared with the scene's.

    python examples/bouncing_sphere.py [out-folder]
"""

import sys

import numpy as np

import demflow

E = 0.6        # restitution coefficient of the scene
SCENE = {
    "name": "bouncing_sphere",
    "domain": {"lo": [-0.05, -0.05, 0.0], "hi": [0.05, 0.05, 0.1]},   # m
    "materials": {"steel": {"density": 7800.0, "youngs_modulus": 2.0e8, "poisson_ratio": 0.3}},
    "contact": {"restitution": E, "friction": 0.0, "clip_attraction": False},
    "walls": {"box": True},
    "gravity": [0.0, 0.0, -9.81],                                       # m/s^2
    "time": {"dt": 2.0e-6, "steps": 1},
    "particles": [{"list": [{"position": [0.0, 0.0, 0.02], "radius": 0.005,
                             "velocity": [0.0, 0.0, -1.0], "material": "steel"}]}],
}

R = 0.005       # m
out = sys.argv[1] if len(sys.argv) > 1 else "out/bouncing_sphere"
with demflow.load(SCENE, out=out, overwrite=True) as sim:
    samples = []        # (height of the sphere's bottom above the floor (m), v_z (m/s))

    def record(s):
        p = s.particles("x", "v")
        samples.append((p["x"][0, 2] - R, p["v"][0, 2]))

    sim.every(1, record)
    sim.run(20_000)                                  # 0.04 s: one bounce and its rise
    gap, vz = np.array(samples).T
    first_touch = int(np.argmax(gap <= 0.0))
    left = first_touch + int(np.argmax(gap[first_touch:] > 0.0))
    before, after = -vz[first_touch - 1], vz[left]
    print(f"impact speed {before:.4f} m/s, rebound speed {after:.4f} m/s "
          f"(contact {left - first_touch} steps of {sim.dt:g} s)")
    print(f"restitution {after / before:.4f} (scene: {E}; gravity also acts during the "
          f"contact, g t_c = {9.81 * (left - first_touch) * sim.dt:.1e} m/s)")
    path = sim.checkpoint()
    print(f"checkpoint {path} at step {sim.step}")
