# The paper's circle sheet (built-in geometry; cell defaults for bonds, sheet and jitter).
shape: circle
name: circle
