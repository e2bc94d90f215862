# The reference gravity-packing benchmark (1,000,188 particles): a closed cube of 1 m edges whose
# lower half is divided into [126, 126, 63] cubic cells with a sphere at each centre; speeds uniform in
# [0, 0.1] m/s in uniformly random directions; gravity; dt = 1e-8 s; 10,000 steps.
#
# Choices the benchmark leaves open, and why:
# - diameter_fraction 0.9: the spheres start 10 % of a cell edge apart, so that the lattice is
#   valid (no initial overlap) and stays contact-free for the benchmark's 1e-4 s (a particle
#   moves at most 10 um), as in the published runs; the cost is contact search, walls,
#   gravity and integration on every particle.
# - soda-lime glass beads: density 2500 kg/m^3, E = 63 GPa, nu = 0.22 (a real material,
#   not a softened one: dt = 1e-8 s is 0.003 of its Rayleigh time).
# - restitution 0.5, friction 0.5: typical of glass beads; history is built and remapped.
name: packing1m
domain: {lo: [0.0, 0.0, 0.0], hi: [1.0, 1.0, 1.0]}
materials:
  glass: {density: 2500.0, youngs_modulus: 6.3e10, poisson_ratio: 0.22}
contact: {law: hertz_mindlin, restitution: 0.5, friction: 0.5}
walls: {box: true}
gravity: [0.0, 0.0, -9.81]
time: {dt: 1.0e-8, steps: 10000}
particles:
  - lattice:
      region: {lo: [0.0, 0.0, 0.0], hi: [1.0, 1.0, 0.5]}
      cells: [126, 126, 63]
      diameter_fraction: 0.9
      speed: [0.0, 0.1]
      seed: 2023
      material: glass
