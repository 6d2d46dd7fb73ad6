# The paper's hexagon sheet (built-in geometry; cell defaults for bonds, sheet and jitter).
shape: hexagon
name: hexagon
