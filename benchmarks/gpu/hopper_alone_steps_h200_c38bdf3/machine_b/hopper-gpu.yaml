name: hopper-gpu
domain:
  lo:
  - -0.06
  - -0.06
  - -0.08
  hi:
  - 0.06
  - 0.06
  - 0.15
materials:
  beads:
    density: 2500.0
    youngs_modulus: 5.0e6
    poisson_ratio: 0.25
contact:
  law: hertz_mindlin
  restitution: 0.5
  friction: 0.5
  rolling_friction: 0.02
walls:
  box: true
  meshes:
  - file: /work/main/configs/geometry/hopper.stl
gravity:
- 0.0
- 0.0
- -9.81
time:
  dt: auto
  steps: 1
neighbour:
  skin: 0.00024000000000000003
particles:
- file:
    path: /tmp/hop/work/hopper-bed-110.h5
    material: beads
output:
  thermo: 100
