"""The application layer: the runs that wire the emulator (sim_bus) and the estimator together."""
