# A rotating drum: 3,600 glass-like spheres (d = 2.4 mm) fill about a third of a drum of
# radius 50 mm and depth 40 mm turning at 30 rpm about the horizontal y axis (Froude number
# Omega^2 R / g = 0.05: the rolling regime). The drum is an analytic cylinder and its end
# plates are planes turning with it; snapshots.h5 /totals/wall_load holds the force (N) and
# torque (N m) on each, the drive torque being the cylinder's torque about y. SI units.
name: drum
domain: {lo: [-0.055, -0.025, -0.055], hi: [0.055, 0.025, 0.055]}   # m
materials:
  beads: {density: 2500.0, youngs_modulus: 5.0e6, poisson_ratio: 0.25}   # kg/m^3, Pa, -
contact:
  law: hertz_mindlin
  restitution: 0.5
  friction: 0.5
  rolling_friction: 0.02
walls:
  cylinders:
    - {point: [0.0, 0.0, 0.0], axis: [0.0, 1.0, 0.0], radius: 0.05, inside: true,
       motion: {rpm: 30}}                  # turns about its own axis
  planes:                                  # the end plates, turning with the drum
    - {point: [0.0, -0.02, 0.0], normal: [0.0, 1.0, 0.0],
       motion: {rpm: 30, axis: [0.0, 1.0, 0.0], origin: [0.0, 0.0, 0.0]}}
    - {point: [0.0, 0.02, 0.0], normal: [0.0, -1.0, 0.0],
       motion: {rpm: 30, axis: [0.0, 1.0, 0.0], origin: [0.0, 0.0, 0.0]}}
gravity: [0.0, 0.0, -9.81]                 # m/s^2
time: {dt: auto, end_time: 2.0}            # s: one turn
particles:
  - lattice:
      region: {lo: [-0.03, -0.018, -0.036], hi: [0.03, 0.018, 0.009]}
      cells: [20, 12, 15]
      diameter_fraction: 0.8
      speed: [0.0, 0.1]                    # m/s
      seed: 1
      material: beads
output:
  snapshots: {every: 1000}
  checkpoints: {every: 5000, keep: 2}
  rerun: {every: 1000}
