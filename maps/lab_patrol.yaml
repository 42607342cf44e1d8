# The paper's surveillance experiment (DESIGN §7): the same 3.5 m x 3.5 m
# area with one obstacle in the middle. gracenav shapes format.
name: lab_patrol
bounds: {min: [0.0, 0.0], max: [3.5, 3.5]}
obstacles:
  - box: {center: [1.75, 1.75], half_extents: [0.25, 0.25]}
