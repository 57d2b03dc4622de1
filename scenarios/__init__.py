"""A data package: the scenario files, shipped in the wheel as ``hil.scenarios`` (see hil.resources)."""
