# The paper's triangle (190 mm sides, 60 degree corners) placed with its chisel-facing edge on the line where
# the training shapes' lie: 80 mm from the sheet frame's origin on the chisel arm's side (square 80, circle 85,
# octagon 81, hexagon 80 mm; the built-in triangle, centred like them, has it at 55 mm, 25 mm further from the
# chisel than any demonstration's). The paper's triangle tests the acute corners ("extrapolation, 60 degree
# corners"); the built-in one also tests a 25 mm extrapolation of where the first edge is. This one separates
# the two (docs/learning.md, thirteenth round). Cell defaults for bonds, sheet and jitter.
shape: polygon
name: triangle_edge_aligned
vertices: [[-0.09526, -0.08], [0.09526, -0.08], [0.0, 0.085]]
