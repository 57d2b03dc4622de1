"""A data package: the bus contract (adcs.dbc), shipped in the wheel as ``hil.dbc`` (see hil.resources)."""
