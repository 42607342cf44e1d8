# The paper's point-to-point experiment (DESIGN §7): a 3.5 m x 3.5 m free
# area with two obstacles. gracenav shapes format, see src/map/mod.rs.
name: lab
bounds: {min: [0.0, 0.0], max: [3.5, 3.5]}
obstacles:
  - box: {center: [1.25, 2.25], half_extents: [0.2, 0.2]}
  - circle: {center: [2.75, 1.25], radius: 0.2}
