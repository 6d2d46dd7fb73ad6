# The paper's triangle sheet (built-in geometry; cell defaults for bonds, sheet and jitter).
shape: triangle
name: triangle
