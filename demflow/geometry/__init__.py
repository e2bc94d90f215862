"""Wall geometry: planes, cylinders and triangle meshes, their prescribed motion, and the
arrays that the wall row (:mod:`demflow.kernels.wall_rows`) reads."""
