# A small gravity packing that settles visibly: 3,072 glass-like spheres (soft modulus, so
# that dt can be large) dropped from a lattice into a closed 10 cm box. dt: auto resolves
# each contact in 30 steps at the fastest expected impact (free fall over the box).
name: demo
domain: {lo: [0.0, 0.0, 0.0], hi: [0.1, 0.1, 0.1]}
materials:
  beads: {density: 2500.0, youngs_modulus: 5.0e6, poisson_ratio: 0.25}   # kg/m^3, Pa, -
contact:
  law: hertz_mindlin
  restitution: 0.5
  friction: 0.5
  rolling_friction: 0.02
walls: {box: true}
gravity: [0.0, 0.0, -9.81]     # m/s^2
time: {dt: auto, end_time: 0.25}   # s
particles:
  - lattice:
      region: {lo: [0.0, 0.0, 0.02], hi: [0.1, 0.1, 0.1]}
      cells: [16, 16, 12]
      diameter_fraction: 0.8
      speed: [0.0, 0.2]          # m/s
      seed: 1
      material: beads
output:
  snapshots: {every: 500}
  checkpoints: {every: 2000, keep: 2}
  rerun: {every: 500}
