"""Benchmarks behind `dpaftg bench ...`: each module registers one sub-command."""
