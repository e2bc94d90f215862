# Two beads meeting head-on at 1 m/s: the smallest scene with a closed-form answer
# (restitution = the input e when attraction is not clipped), used by `demflow tradeoff`.
name: impact
domain: {lo: [-0.02, -0.02, -0.02], hi: [0.02, 0.02, 0.02]}
materials:
  beads: {density: 2500.0, youngs_modulus: 5.0e6, poisson_ratio: 0.25}   # kg/m^3, Pa, -
contact:
  law: hertz_mindlin
  restitution: 0.5
  friction: 0.5
  clip_attraction: false
gravity: [0.0, 0.0, 0.0]
time: {rayleigh_fraction: 0.1, end_time: 0.003}   # s
particles:
  - list:
      - {position: [-0.0051, 0.0, 0.0], radius: 0.005, velocity: [0.5, 0.0, 0.0], material: beads}
      - {position: [0.0051, 0.0, 0.0], radius: 0.005, velocity: [-0.5, 0.0, 0.0], material: beads}
