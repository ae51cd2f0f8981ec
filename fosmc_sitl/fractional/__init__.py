"""Fractional calculus at constant cost per step: SOE kernels, streaming operators, FDE solver."""
from .bank import Bank, caputo_bank, integral_bank
from .operators import CaputoDerivative, HorizonError, RLIntegral
from .soe import SOETable, soe_table
from .solver import FDESolver, Status, solve_fde

__all__ = [
    "Bank", "caputo_bank", "integral_bank", "CaputoDerivative", "HorizonError", "RLIntegral",
    "SOETable", "soe_table", "FDESolver", "Status", "solve_fde",
]
