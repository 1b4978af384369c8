"""The mock radio: an emulated Crazyflie behind the real cflib (work in progress, issue 3).

See :mod:`cfswarm.mock.contract` for how its parts fit together.
"""
