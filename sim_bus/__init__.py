"""The board emulator: the gyro and magnetometer boards and the OBC clock on a CAN bus, and the
faults it can inject."""
