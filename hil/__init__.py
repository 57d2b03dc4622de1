"""The shared core (physics, the bus contract, file schemas, bus and capture I/O), and on top
the application layer and the ``hil`` command line."""
