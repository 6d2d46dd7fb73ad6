"""Other tools' formats: LeRobot datasets (``lerobot``). Each format's libraries are an extra, imported lazily."""
