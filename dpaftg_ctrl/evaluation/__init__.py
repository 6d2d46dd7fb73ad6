"""The paper's evaluation protocol in simulation (`dpaftg eval`): trials, aggregation, tables, plots."""
