"""Pure physics, compiled: quaternions, orbit, geomagnetic field, attitude dynamics, sensor
models and the truth they make."""
