"""
Estimation: from closed-loop poses to calibrated parameters and their uncertainty.

    residual.py         r = |E - D| - L per pose, its Jacobians, noise weights
    solver.py           Levenberg-Marquardt (robust losses), the paper's Gauss-Newton
    identifiability.py  rank at a consistent point, named null directions, held set
    calibrate.py        the engine: identifiability, robust fit, outliers, uncertainty
"""
