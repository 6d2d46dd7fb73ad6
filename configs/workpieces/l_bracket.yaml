# A non-convex sheet (an L), to show a workpiece given by its vertices (metres, sheet frame, CCW or CW).
# Everything but shape and vertices is optional; these override the cell's simulation defaults.
shape: polygon
name: l_bracket
vertices: [[-0.08, -0.08], [0.08, -0.08], [0.08, 0.0], [0.0, 0.0], [0.0, 0.08], [-0.08, 0.08]]
bonds: {count: 16, strength_mean: 8.0, strength_spread: 0.2, spatial_variation: 0.2}
jitter: {scale: 0.03, xy: 0.008, yaw: 0.05}
