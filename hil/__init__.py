"""The shared core (physics, the bus contract, file schemas, bus and capture I/O), and on top
the application layer and the ``hil`` command line."""

from hil.io.mf4 import defer_asammdf

defer_asammdf()  # before anything imports python-can: see hil/io/mf4.py
