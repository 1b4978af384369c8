"""The particle simulator of the method, and sweeps over it."""
