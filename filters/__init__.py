"""A data package: the filter files, shipped in the wheel as ``hil.filters`` (see hil.resources)."""
