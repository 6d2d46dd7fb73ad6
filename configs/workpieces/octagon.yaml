# The paper's octagon sheet (built-in geometry; cell defaults for bonds, sheet and jitter).
shape: octagon
name: octagon
