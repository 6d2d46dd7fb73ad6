# The paper's square sheet (built-in geometry; cell defaults for bonds, sheet and jitter).
shape: square
name: square
