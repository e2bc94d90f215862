# Discharge of a conical silo: 4,096 glass-like spheres (d = 3.3 mm) settle from a lattice
# into a silo of radius 50 mm whose 30-degree cone ends in an open orifice of diameter 20 mm
# (about 6 d), and flow out onto the floor of the box below. The silo is a triangle mesh
# (configs/geometry/hopper.stl, written by tools/make_geometry.py); snapshots.h5
# /totals/wall_load holds the force on it (N) over time. All quantities in SI units.
name: hopper
domain: {lo: [-0.06, -0.06, -0.08], hi: [0.06, 0.06, 0.15]}   # m
materials:
  beads: {density: 2500.0, youngs_modulus: 5.0e6, poisson_ratio: 0.25}   # kg/m^3, Pa, -
contact:
  law: hertz_mindlin
  restitution: 0.5
  friction: 0.5
  rolling_friction: 0.02
walls:
  box: true                               # the floor that catches the discharge
  meshes:
    - {file: geometry/hopper.stl}          # relative to this file; lengths in m
gravity: [0.0, 0.0, -9.81]                 # m/s^2
time: {dt: auto, end_time: 1.0}            # s
neighbour: {skin: 0.001}                   # m, 0.3 d: the falling spheres move fast
particles:
  - lattice:
      region: {lo: [-0.033, -0.033, 0.075], hi: [0.033, 0.033, 0.141]}
      cells: [16, 16, 16]
      diameter_fraction: 0.8
      speed: [0.0, 0.1]                    # m/s
      seed: 1
      material: beads
output:
  snapshots: {every: 1000}
  checkpoints: {every: 5000, keep: 2}
  rerun: {every: 1000}
