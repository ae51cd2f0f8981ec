"""fosmc_sitl: the science of fosmc-sitl (fractional calculus, model, controllers, metrics).

Pure and deterministic: no sockets, clocks, globals or prints.
"""
__version__ = "0.1.0"
