# A regular pentagon (circumradius 95 mm), one edge facing the chisel arm.
shape: polygon
name: pentagon
vertices: [[-0.05584, -0.07686], [0.05584, -0.07686], [0.09035, 0.02936], [0.0, 0.095], [-0.09035, 0.02936]]
