"""Transport adapters of the mock radio: how cflib reaches the emulated Crazyflies."""
