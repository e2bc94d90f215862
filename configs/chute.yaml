# A slice of a chute: 2,000 glass-like spheres (d = 1.8 .. 2.0 mm) flowing down a rough base
# of 200 fixed spheres (d = 2 mm, touching), periodic along the flow (x) and across it (y),
# gravity tilted by 26 degrees along +x (the steady-flow range of Silbert et al., Phys.
# Rev. E 64 (2001) 051302). The flow starts from a loose lattice and accelerates; the
# kinetic energy of the thermo lines follows it. All quantities in SI units.
name: chute
domain: {lo: [0.0, 0.0, 0.0], hi: [0.04, 0.02, 0.06], periodic: [x, y]}   # m
materials:
  beads: {density: 2500.0, youngs_modulus: 5.0e6, poisson_ratio: 0.25}   # kg/m^3, Pa, -
contact:
  law: hertz_mindlin
  restitution: 0.6
  friction: 0.5
  rolling_friction: 0.02
walls:
  box: true                                # a floor under the base and a lid: z only
gravity: [4.30045, 0.0, -8.81720]          # 9.81 m/s^2 tilted by 26 degrees along +x
time: {dt: auto, end_time: 0.5}            # s
neighbour: {skin: 0.0004}                  # m
particles:
  - lattice:                               # the rough base: these spheres never move
      region: {lo: [0.0, 0.0, 0.0], hi: [0.04, 0.02, 0.002]}
      cells: [20, 10, 1]
      diameter_fraction: 1.0
      material: beads
    fixed: true
  - lattice:                               # the bed, polydisperse against crystallising
      region: {lo: [0.0, 0.0, 0.0021], hi: [0.04, 0.02, 0.0221]}
      cells: [20, 10, 10]
      radius: {kind: uniform, min: 0.0009, max: 0.001}   # m
      speed: [0.0, 0.05]                   # m/s
      seed: 1
      material: beads
output:
  snapshots: {every: 2000}
  checkpoints: {every: 10000, keep: 2}
