"""dpaftg core: data types, device interfaces, clock, config, registry, robot model, runtime, CLI."""

__version__ = "0.1.0"
