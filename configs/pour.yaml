# A pour: 5,000 glass-like spheres with a log-normal size distribution (mean diameter 2 mm)
# poured from a funnel-like cylinder at 10,000 spheres/s onto the floor of a box, where they
# build a heap. The run starts empty; the snapshots' totals /totals/inserted count what has
# come in. All quantities in SI units.
name: pour
domain: {lo: [-0.05, -0.05, 0.0], hi: [0.05, 0.05, 0.1]}   # m
materials:
  beads: {density: 2500.0, youngs_modulus: 5.0e6, poisson_ratio: 0.25}   # kg/m^3, Pa, -
contact:
  law: hertz_mindlin
  restitution: 0.5
  friction: 0.5
  rolling_friction: 0.05
walls:
  box: true
gravity: [0.0, 0.0, -9.81]                 # m/s^2
time: {dt: auto, end_time: 1.0}            # s
neighbour: {skin: 0.0004}                  # m
particles:
  - insert:
      region:
        cylinder: {point: [0.0, 0.0, 0.08], axis: [0.0, 0.0, 1.0], radius: 0.012,
                   length: [0.0, 0.015]}   # m
      rate: 10000.0                        # spheres/s
      count: 5000
      interval: 0.005                      # s between insertions
      velocity: [0.0, 0.0, -0.5]           # m/s
      radius: {kind: lognormal, mean: 0.001, std: 0.0002, min: 0.0006, max: 0.0015}   # m
      material: beads
      seed: 1
output:
  snapshots: {every: 5000}
  checkpoints: {every: 20000, keep: 2}
